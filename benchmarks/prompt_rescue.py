"""Tuning that does not stall: `goalbank tune TASK` with its defaults, from a user's poor phrasing.

    python benchmarks/prompt_rescue.py                   # every task below, 2 tuning seeds
    python benchmarks/prompt_rescue.py --quick           # a small smoke run

The tasks and their phrasings (and the paraphrases in their specs) were committed before any
was scored (adapters/babyai/tasks, "prompt-rescue benchmark"). Every task tried is reported:

1. each task's prompt and canonical phrase are scored on the held-out id and ood seeds;
2. tasks whose prompt scores below 0.10 on id are tuned with the defaults, 2 seeds each, and
   near-ceiling tasks (prompt >= 0.95) are tuned too, to show they keep their score;
3. the canonical phrase is the yardstick, so it is never a start candidate here, and neither
   is any goal tuned for the same task (each tune gets a fresh bank: start candidates are the
   spec's paraphrases only).

The target: the tuned goal's id success, averaged over tasks and seeds, reaches 80% of the
canonical phrase's. Writes benchmarks/results/prompt_rescue.{json,png}.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.config import TuneConfig
from goalbank.evaluate import evaluate_goal
from goalbank.progress import make_progress
from goalbank.registry import get_family
from goalbank.stats import mean_ci, paired_diff_ci
from goalbank.tasks import load_task

POOR_TASKS = [  # committed with their phrasings before scoring (adapters/babyai/tasks)
    "pickup_yellow_key", "pickup_red_box", "pickup_grey_ball", "pickup_green_ball", "pickup_blue_key",
    "pickup_grey_box", "pickup_purple_key", "goto_yellow_ball", "goto_green_box", "goto_purple_key",
    # second batch, written and committed before any was scored (5 of the first 10 scored below 0.10)
    "pickup_red_key", "pickup_blue_ball", "pickup_purple_box", "pickup_yellow_ball",
]  # fmt: skip
CEILING_TASKS = ["goto_grey_key", "pickup_green_key"]  # shipped earlier, prompts near the ceiling
POOR_BELOW, CEILING_FROM = 0.10, 0.95
OUT = Path(__file__).parent / "results" / "prompt_rescue"


def score(adapter: Any, spec: Any, text: str, episodes: int) -> dict[str, np.ndarray]:
    goal = adapter.initial_goal({"kind": "text", "text": text})
    return {s: evaluate_goal(adapter, spec, goal, s, episodes, envs=64).values for s in spec.eval}


def tune_one(adapter: Any, task: str, seed: int, episodes: int, canonical: dict[str, np.ndarray],
             quick: bool, console: Console) -> dict[str, Any]:
    spec = load_task(task)
    over: dict[str, Any] = {"seed": seed, "eval_episodes": episodes, "start_sources": ["paraphrases", "bank"]}
    if quick:
        over.update(iterations=1, rollouts=100, min_winners=5, max_iteration_rollouts=300, val_episodes=100,
                    stop_episodes=100, preflight_episodes=50, epochs=10, max_epochs=20, start_episodes=50)
    cfg = TuneConfig.resolve(adapter, spec.tuning, over)
    with tempfile.TemporaryDirectory() as tmp, make_progress(console) as progress:
        t0 = time.perf_counter()
        report = tune(spec, adapter, GoalBank(Path(tmp) / "bank"), cfg, progress=progress, log=console.print)
        seconds = time.perf_counter() - t0
    row: dict[str, Any] = {"task": task, "seed": seed, "seconds": round(seconds, 1), "stopped": report.stopped,
                           "start": {k: v for k, v in report.start.items()},
                           "iterations": [{k: it.get(k) for k in ("iteration", "outcome", "n_rollouts", "n_success",
                                                                  "gain_test", "version")}
                                          | {"best_epoch": (it.get("optimize") or {}).get("best_epoch")}
                                          for it in report.iterations]}
    for split in spec.eval:
        rows = report.comparison(split)
        final, base = report.evals[-1][split] if report.evals else report.baseline[split], report.baseline[split]
        row[split] = {
            "prompt": base.estimate.to_dict(),
            "final": final.estimate.to_dict(),
            "diff_vs_prompt": paired_diff_ci(final.values, base.values[: len(final.values)]).to_dict(),
            "canonical": mean_ci(canonical[split]).to_dict(),
            "share_of_canonical": final.estimate.mean / max(canonical[split].mean(), 1e-9),
            "per_iteration": [{"stage": r["stage"], "mean": r["estimate"].mean, "n": r["estimate"].n} for r in rows],
        }
    return row


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r["task"] for r in result["tuned"]})
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(tasks) + 2), 3.8))
    for i, t in enumerate(tasks):
        rows = [r for r in result["tuned"] if r["task"] == t]
        ax.plot([i - 0.2], [rows[0]["id"]["prompt"]["mean"]], "x", color="gray")
        for r in rows:
            f = r["id"]["final"]
            ax.errorbar([i], [f["mean"]], yerr=[[f["mean"] - f["lo"]], [f["hi"] - f["mean"]]], fmt="o", color="tab:blue", capsize=3)
        ax.plot([i + 0.2], [rows[0]["id"]["canonical"]["mean"]], "D", mfc="none", color="black")
    ax.set_xticks(range(len(tasks)), tasks, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("id success (95% CI)")
    ax.set_title("goalbank tune, defaults: prompt (x), tuned (o, 2 seeds), canonical (◇)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=POOR_TASKS + CEILING_TASKS)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--quick", action="store_true", help="2 tasks, 1 seed, 200 episodes, 1 short iteration")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--merge", nargs="+", type=Path, help="combine the JSON of runs over disjoint task lists")
    args = ap.parse_args()
    if args.merge:
        return merge(args.merge, args.out)
    torch.set_num_threads(1)
    if args.quick:
        args.tasks, args.seeds, args.episodes = args.tasks[:2], [0], 200
    cmd = "python benchmarks/prompt_rescue.py" + (" --quick" if args.quick else "") + " --tasks " + " ".join(args.tasks)
    console = Console(stderr=True)
    adapter = get_family("babyai").build_adapter(load_task(args.tasks[0]))
    t0 = time.perf_counter()
    screened, tuned = [], []
    for task in args.tasks:
        spec = load_task(task)
        prompt = score(adapter, spec, spec.prompt["text"], args.episodes)
        canonical = score(adapter, spec, spec.canonical_prompt, args.episodes)
        row = {"task": task, "prompt_text": spec.prompt["text"], "paraphrases": spec.prompt.get("paraphrases", []),
               "prompt": {s: mean_ci(v).to_dict() for s, v in prompt.items()},
               "canonical": {s: mean_ci(v).to_dict() for s, v in canonical.items()}}
        p_id = row["prompt"]["id"]["mean"]
        row["group"] = "poor" if p_id < POOR_BELOW else "ceiling" if p_id >= CEILING_FROM else "middle (not tuned)"
        screened.append(row)
        console.print(f"{task}: prompt id {p_id:.3f}, canonical {row['canonical']['id']['mean']:.3f} -> {row['group']}")
        if row["group"] != "middle (not tuned)":
            tuned += [tune_one(adapter, task, s, args.episodes, canonical, args.quick, console) | {"group": row["group"]}
                      for s in args.seeds]
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.with_suffix(".partial.json").write_text(json.dumps(
                {"command": cmd + " (partial)", "episodes": args.episodes, "seeds": args.seeds,
                 "screened": screened, "tuned": tuned}, indent=1))
    result = {"command": cmd,
              "episodes": args.episodes, "seeds": args.seeds, "wall_seconds": round(time.perf_counter() - t0, 1),
              "machine": f"{platform.machine()}, {torch.get_num_threads()} torch thread(s)",
              "screened": screened, "tuned": tuned}
    write(result, args.out)
    args.out.with_suffix(".partial.json").unlink(missing_ok=True)
    console.print(json.dumps(result["summary"], indent=1))


def summarize(tuned: list[dict[str, Any]]) -> dict[str, Any]:
    poor = [r for r in tuned if r["group"] == "poor"]
    return {
        "poor_tasks": sorted({r["task"] for r in poor}),
        "mean_share_of_canonical_id": float(np.mean([r["id"]["share_of_canonical"] for r in poor])) if poor else None,
        "mean_final_id": float(np.mean([r["id"]["final"]["mean"] for r in poor])) if poor else None,
        "mean_canonical_id": float(np.mean([r["id"]["canonical"]["mean"] for r in poor])) if poor else None,
        "mean_seconds_poor": float(np.mean([r["seconds"] for r in poor])) if poor else None,
        "ceiling_significant_losses": [f"{r['task']} seed {r['seed']}" for r in tuned
                                       if r["group"] == "ceiling" and r["id"]["diff_vs_prompt"]["hi"] < 0],
        "target_share": 0.8,
    }


def write(result: dict[str, Any], out: Path) -> None:
    result["summary"] = summarize(result["tuned"])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    if result["tuned"]:
        plot(result, out.with_suffix(".png"))


def merge(paths: list[Path], out: Path) -> None:
    """One result from runs over disjoint task lists (run side by side, one core each)."""
    parts = [json.loads(p.read_text()) for p in paths]
    for p, part in zip(paths, parts, strict=True):  # a run stopped after its last finished task
        part.setdefault("command", f"(stopped early; finished tasks from {p.name})")
        part.setdefault("wall_seconds", sum(r["seconds"] for r in part["tuned"]))
    result = {**parts[0], "command": " && ".join(p["command"] for p in parts),
              "wall_seconds": max(p["wall_seconds"] for p in parts),
              "screened": [r for p in parts for r in p["screened"]], "tuned": [r for p in parts for r in p["tuned"]],
              "runs": [{"command": p["command"], "wall_seconds": p["wall_seconds"]} for p in parts]}
    write(result, out)


if __name__ == "__main__":
    main()
