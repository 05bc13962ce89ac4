"""Why the 2026-12-14 robustness table and `goalbank reproduce` disagree on "grab the azure crate".

The older table (README, embedded-default section) has it going from 0.032 to 0.930 in 3
iterations; `goalbank reproduce`'s robustness experiment reached 0.202 on the same policy. This
reruns the older code itself, commit 30c6dca, on that prompt with the older benchmark's settings
(`benchmarks/embedded_default.py` of that commit: its robustness rows, 500 paired seeds per split)
on several tuning seeds, and records each iteration's rollouts, successes and pairs. It must run
against a checkout of that commit, not this one:

    git worktree add /tmp/goalbank-30c6dca 30c6dca
    ln -s /tmp/goalbank-30c6dca/adapters /tmp/goalbank-30c6dca/goalbank/adapters
    ln -s /tmp/goalbank-30c6dca/cli /tmp/goalbank-30c6dca/goalbank/cli
    PYTHONPATH=/tmp/goalbank-30c6dca python benchmarks/old_code_rescue.py --seeds 0 1 2

(The two links are needed because this checkout's editable install maps `goalbank.adapters` to
its own `adapters/`.) Writes benchmarks/results/old_code_rescue.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

import goalbank

OLD_COMMIT = "30c6dca"
PROMPT = "grab the azure crate"


def run_seed(seed: int, episodes: int) -> dict:
    from goalbank.bank.store import GoalBank  # noqa: I001 (pgt and tuner are 30c6dca modules, unknown here)
    from goalbank.pgt import tune  # the older module layout: this file runs only against 30c6dca
    from goalbank.registry import get_family
    from goalbank.tasks import load_task
    from goalbank.tuner import TuneConfig

    base = load_task("pickup_blue_box")
    adapter = get_family("babyai").load("adapter")(base)
    spec = dataclasses.replace(base, prompt={"kind": "text", "text": PROMPT})
    cfg = TuneConfig.resolve(adapter, spec.tuning, {"eval_episodes": episodes, "preflight_episodes": 0, "seed": seed})
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        report = tune(spec, adapter, GoalBank(Path(tmp) / "bank"), cfg, log=lambda _m: None)
    keep = ("iteration", "n_rollouts", "n_success", "pairs", "version", "unchanged", "rejected")
    return {
        "seed": seed, "config": dataclasses.asdict(cfg),
        "prompt": {s: float(np.mean(r.values)) for s, r in report.baseline.items()},
        "iterations": [{s: float(np.mean(r.values)) for s, r in ev.items()} for ev in report.evals],
        "records": [{k: it[k] for k in keep if k in it} for it in report.iterations],
        "seconds": round(time.perf_counter() - t0, 1),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--episodes", type=int, default=500)  # the older robustness rows' count
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "old_code_rescue.json")
    args = ap.parse_args()
    if not Path(goalbank.__file__).parent.joinpath("pgt.py").exists():
        raise SystemExit(f"run this against a checkout of {OLD_COMMIT} (see the docstring), not {goalbank.__file__}")
    rows = []
    for seed in args.seeds:
        rows.append(run_seed(seed, args.episodes))
        r = rows[-1]
        print(f"seed {seed}: id {r['prompt']['id']:.3f} -> " + " -> ".join(f"{it['id']:.3f}" for it in r["iterations"])
              + "  (successes/pairs per iteration: " + ", ".join(f"{x.get('n_success')}/{x.get('pairs')}" for x in r["records"]) + ")")  # fmt: skip
    out = {"command": f"PYTHONPATH=<checkout of {OLD_COMMIT}> python benchmarks/old_code_rescue.py --seeds "
                      + " ".join(map(str, args.seeds)), "commit": OLD_COMMIT, "prompt": PROMPT, "task": "pickup_blue_box",
           "episodes": args.episodes, "rows": rows}  # fmt: skip
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
