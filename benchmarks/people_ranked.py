"""Issue 18: the people-ranked loop on the embedded default, with a scripted rater standing in
for a person: label rollouts on the real page -> tune on the labels -> blind A/B on the page
-> TrueSkill ratings in the bank, and the hidden criterion measured on the compared episodes.

The rater (goalbank.labelling.scripted) drives Debian's chromium through Playwright and prefers
episodes that reach the yellow ball and, between those, keep clear of the walls
(adapters/babyai/criteria.py). Tuning sees only its answers. Writes
benchmarks/results/people_ranked.json.

    python benchmarks/people_ranked.py [--rollouts 40] [--labels 120] [--episodes 40] [--seed 0] [--rounds 1]
                                       [--pairs balanced|uncertain] [--labelled-pairs answers|ranked] [--threads 1]

With --rounds K, each round after the first rolls out from the previous round's tuned goal
(`goalbank tune --from`), as PGT iterates; the blind comparison is the last round's goal
against the prompt.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from goalbank.labelling.choice import PAIR_RULES

RESULTS = Path(__file__).resolve().parent / "results"
TASK = "clear_of_walls"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "goalbank.cli.app", *args], capture_output=True, text=True, env=env)


def serve(env: dict[str, str], *args: str) -> tuple[subprocess.Popen, str]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "goalbank.cli.app", "label", *args, "--port", str(port),
                             "--rater", "scripted"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**env, "COLUMNS": "400"})
    url = None
    while url is None:
        line = proc.stdout.readline()  # type: ignore[union-attr]
        if not line and proc.poll() is not None:
            raise SystemExit(proc.stderr.read())  # type: ignore[union-attr]
        found = re.search(r"open (http://\S+)", line)
        url = found.group(1) if found else None
    for _ in range(200):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            time.sleep(0.1)
    return proc, url


def stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    return out


def scores_of(rollout_dirs: dict[str, Path], ids: dict[str, tuple[str, int]] | None) -> dict[str, dict[str, Any]]:
    """Hidden criterion per item id: from a run's rollouts (ids are trajectory ids) or a
    comparison's (opaque ids mapped to (rollout dir key, seed))."""
    from goalbank.adapters.babyai.criteria import judged, wall_clearance

    from goalbank.records import RolloutSet
    from goalbank.registry import get_family
    from goalbank.tasks import load_task

    spec = load_task(TASK)
    adapter = get_family("babyai").build_adapter(spec, {})
    out: dict[str, dict[str, Any]] = {}
    for key, root in rollout_dirs.items():
        for t in RolloutSet(root).load():
            row = {"judged": judged(t, spec, adapter), "clearance": wall_clearance(t, spec, adapter),
                   "success": float(t.success), "seed": t.seed, "source": key}
            if ids is None:
                out[t.id] = row
            else:
                out[next(i for i, (k, s) in ids.items() if k == key and s == t.seed)] = row
    return out


def command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this run (the options as typed)."""
    opts = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if k != "out" and v is not None)
    return f"python benchmarks/people_ranked.py {opts}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rollouts", type=int, default=40)
    ap.add_argument("--labels", type=int, default=120, help="pairs the rater answers in the tuning round")
    ap.add_argument("--episodes", type=int, default=40, help="seeds per version in the blind comparison")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=1, help="labelling rounds, each from the last tuned goal")
    ap.add_argument("--labelled-pairs", default=None, choices=("answers", "ranked"),
                    help="which pairs each round tunes on (default: the task's)")
    ap.add_argument("--pairs", default=None, choices=tuple(PAIR_RULES),
                    help="the tuning rounds' pair rule on the page (default: the page's, uncertain)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads in every tune and label process: on two, the same seed gave different "
                    "five-round results on two days' machines; on one, two runs under different loads did "
                    "not (docs/labelling.md)")
    ap.add_argument("--out", type=Path, default=RESULTS / "people_ranked.json")
    args = ap.parse_args()
    if args.threads < 1:
        ap.error(f"--threads must be at least 1, not {args.threads}")
    from playwright.sync_api import sync_playwright

    from goalbank.labelling.scripted import label_pairs
    from goalbank.stats import mean_ci, paired_diff_ci

    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=shutil.which("chromium"), args=["--no-sandbox"])
        env = {**os.environ, "GOALBANK_HOME": f"{tmp}/bank", "COLUMNS": "200", "OMP_NUM_THREADS": str(args.threads)}
        rounds: list[dict[str, Any]] = []
        start: list[str] = []  # round 1 starts from the prompt, later rounds from the last tuned goal
        seen: set[Path] = set()
        answered = 0
        for k in range(args.rounds):
            base = ["tune", TASK, "--rollouts", str(args.rollouts), "--seed", str(args.seed + k), *start]
            r = cli(env, *base)
            assert r.returncode == 2, r.stderr
            run = max(set(Path(f"{tmp}/bank/runs/{TASK}").glob("labelled-*")) - seen, key=lambda p: p.stat().st_mtime)
            seen.add(run)
            scores = scores_of({"round": run / "rollouts"}, None)
            server, url = serve(env, str(run), *(["--pairs", args.pairs] if args.pairs else []))
            answered += label_pairs(browser.new_page(), url, lambda i, sc=scores: sc[i]["judged"], args.labels)
            stop(server)
            how = ["--labelled-pairs", args.labelled_pairs] if args.labelled_pairs else []
            r = cli(env, *base, "--labels", str(run / "labels.jsonl"), *how, "--json")
            assert r.returncode == 0, r.stderr
            tuned = json.loads(r.stdout)
            rounds.append({"round": k + 1, "from": start[-1] if start else "prompt", "version": tuned.get("version"),
                           "rollout_success": sum(v["success"] for v in scores.values()) / len(scores),
                           "rollout_clearance": sum(v["clearance"] for v in scores.values()) / len(scores)})
            if tuned.get("version") is None:
                break
            start = ["--from", f"{TASK}:v{tuned['version']}"]
        if tuned.get("version") is None:  # an outcome to report, not a crash
            browser.close()
            result = {"task": TASK, "outcome": "no tuned goal: no checkpoint beat the prompt on held-out labelled "
                      "pairs", "rollouts": args.rollouts, "tuning_labels": answered, "tuned": tuned,
                      "rounds": rounds, "threads": args.threads,
                      "seconds": round(time.time() - t0, 1), "command": command_line(args)}
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(result, indent=1, default=str))
            print(f"{result['outcome']}; held-out loss by epoch {tuned['heldout_loss_by_epoch'][::10]}; "
                  f"wrote {args.out}")
            return
        refs = [f"{TASK}:v1", f"{TASK}:v{tuned['version']}"]
        server, url = serve(env, TASK, "--compare", refs[0], "--compare", refs[1], "--episodes", str(args.episodes))
        (folder,) = Path(f"{tmp}/bank/runs/{TASK}").glob("compare-*")
        body = json.loads((folder / "compare.json").read_text())
        ids = {i: (v["ref"], v["seed"]) for i, v in body["items"].items()}
        dirs = {ref: Path(next(v["rollouts"] for v in body["items"].values() if v["ref"] == ref)) for ref in refs}
        blind = scores_of(dirs, ids)
        compared = label_pairs(browser.new_page(), url, lambda i: blind[i]["judged"], 10 * args.episodes)
        table = stop(server)
        browser.close()
        r = cli(env, "eval", TASK, "--json")
        assert r.returncode in (0, 1), r.stderr
        evaluation = json.loads(r.stdout)
        by_seed = {ref: {row["seed"]: row for row in blind.values() if row["source"] == ref} for ref in refs}
        seeds = sorted(by_seed[refs[0]])
        crit = {}
        for name in ("judged", "clearance", "success"):
            a = [by_seed[refs[1]][s][name] for s in seeds]
            b = [by_seed[refs[0]][s][name] for s in seeds]
            crit[name] = {"tuned": mean_ci(a).to_dict(), "prompt": mean_ci(b).to_dict(),
                          "tuned - prompt": paired_diff_ci(a, b).to_dict()}
    result = {"task": TASK, "rater": "scripted (stands in for a person; hidden criterion: success, then wall "
              "clearance)", "rollouts": args.rollouts, "tuning_labels": answered, "comparisons": compared,
              "tuned": tuned, "rounds": rounds, "versions": refs, "ratings": evaluation, "hidden_criterion": crit,
              "threads": args.threads,
              "ratings_table": table, "seconds": round(time.time() - t0, 1),
              "command": command_line(args)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, default=str))
    print(table)
    for name, row in crit.items():
        d = row["tuned - prompt"]
        print(f"{name}: prompt {row['prompt']['mean']:.3f}, tuned {row['tuned']['mean']:.3f}, "
              f"tuned - prompt {d['mean']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}]")
    print(f"wrote {args.out} in {result['seconds']:.0f} s")


if __name__ == "__main__":
    main()
