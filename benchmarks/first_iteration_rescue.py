"""One PGT iteration from a poor phrasing, under four settings, on several tuning seeds.

`goalbank reproduce` tuned "grab the azure crate" (pickup_blue_box, 3% success) to 0.202 in 3
iterations, where the 2026-12-14 code had reached 0.930 (benchmarks/old_code_rescue.py reruns
that code). This isolates the first iteration, on the same rollouts for each seed:

- `protocol`: the reproduce protocol (blocks of 300 rollouts until 40 winners, up to 3,000;
  lr 3e-3 with projection; up to 100 epochs while validation prefers the last checkpoint);
- `one_block`: the same with one block of 300 rollouts, however few its winners;
- `protocol_300_epochs`: the protocol with up to 300 epochs (added after `protocol` kept its
  last checkpoint, at the 100-epoch limit, on every seed);
- `old_settings`: one block, lr 1e-3 without projection, 50 epochs, 5 checkpoints (the settings
  the 2026-12-14 results were made with, as benchmarks/embedded_default_rerun.py uses them).

    python benchmarks/first_iteration_rescue.py               # every setting x seeds 0 1 2, 2 processes
    python benchmarks/first_iteration_rescue.py --settings one_block   # one setting: the others' rows are kept

Writes benchmarks/results/first_iteration_rescue.json: per run the prompt's and the goal's
success on 500 paired eval seeds per split, and the rollouts, winners and pairs it used.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

PROMPT = "grab the azure crate"
TASK = "pickup_blue_box"
SHARED: dict[str, Any] = {"stop_rule": "fixed", "iterations": 1, "start_from": "prompt", "preflight_episodes": 0,
                          "stop_episodes": 0, "envs": 64, "checkpoint_select": "validation", "val_episodes": 300}  # fmt: skip
SETTINGS: dict[str, dict[str, Any]] = {
    "protocol": {"min_winners": 40, "max_iteration_rollouts": 3000, "max_epochs": 100},
    "one_block": {"min_winners": 0, "max_iteration_rollouts": 300, "max_epochs": 100},
    "protocol_300_epochs": {"min_winners": 40, "max_iteration_rollouts": 3000, "max_epochs": 300},
    "old_settings": {"min_winners": 0, "max_iteration_rollouts": 300, "max_epochs": 0, "lr": 1e-3, "project": False,
                     "checkpoints": 5},
}  # fmt: skip


def run_one(setting: str, seed: int, episodes: int) -> dict[str, Any]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from goalbank.algorithm import tune
    from goalbank.bank.store import GoalBank
    from goalbank.config import TuneConfig
    from goalbank.registry import get_family
    from goalbank.tasks import load_task

    spec = dataclasses.replace(load_task(TASK), prompt={"kind": "text", "text": PROMPT})
    adapter = get_family("babyai").build_adapter(spec)
    over = {**SHARED, **SETTINGS[setting], "seed": seed, "eval_episodes": episodes, "intermediate_eval_episodes": episodes}
    cfg = TuneConfig.resolve(dict(adapter.tuning_defaults), spec.tuning, over)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        report = tune(spec, adapter, GoalBank(Path(tmp) / "bank"), cfg, log=lambda _m: None)
    it = report.iterations[0]
    final = report.evals[-1] if report.evals else report.baseline
    return {
        "setting": setting, "seed": seed, "overrides": over,
        "prompt": {s: float(np.mean(r.values)) for s, r in report.baseline.items()},
        "iter1": {s: float(np.mean(r.values)) for s, r in final.items()},
        "outcome": it.get("outcome"), "n_rollouts": it.get("n_rollouts"), "n_success": it.get("n_success"),
        "pairs": it.get("pairs"), "kept_epoch": (it.get("checkpoint_selection") or {}).get("epoch"),
        "seconds": round(time.perf_counter() - t0, 1),
    }  # fmt: skip


def earlier_rows(path: Path, episodes: int) -> list[dict[str, Any]]:
    """Rows of an earlier run still valid: the same episode count and setting definition."""
    if not path.exists():
        return []
    rows = json.loads(path.read_text())["rows"]
    return [r for r in rows if r["setting"] in SETTINGS
            and r["overrides"] == {**SHARED, **SETTINGS[r["setting"]], "seed": r["seed"],
                                   "eval_episodes": episodes, "intermediate_eval_episodes": episodes}]  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "first_iteration_rescue.json")
    args = ap.parse_args()
    jobs = [(s, seed) for s in args.settings for seed in args.seeds]
    kept = [r for r in earlier_rows(args.out, args.episodes) if (r["setting"], r["seed"]) not in jobs]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.processes) as pool:
        rows = list(pool.map(run_one, [j[0] for j in jobs], [j[1] for j in jobs], [args.episodes] * len(jobs)))
    rows = sorted(kept + rows, key=lambda r: (list(SETTINGS).index(r["setting"]), r["seed"]))
    for r in rows:
        print(f"{r['setting']:>12} seed {r['seed']}: id {r['prompt']['id']:.3f} -> {r['iter1']['id']:.3f}, ood "
              f"{r['prompt']['ood']:.3f} -> {r['iter1']['ood']:.3f} ({r['n_rollouts']} rollouts, {r['n_success']} winners, "
              f"{r['pairs']} pairs, kept epoch {r['kept_epoch']}, {r['outcome']})")  # fmt: skip
    out = {"command": "python benchmarks/first_iteration_rescue.py", "task": TASK, "prompt": PROMPT,
           "episodes": args.episodes, "settings": SETTINGS, "shared": SHARED, "rows": rows,
           "seconds": round(time.perf_counter() - t0, 1)}  # fmt: skip
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
