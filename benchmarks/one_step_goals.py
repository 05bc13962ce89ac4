"""Is an iteration at a large learning rate one optimiser step? DPO, IPO and SLiC-HF, compared.

In `goalbank reproduce`'s loss ablation, DPO and IPO ended with identical per-episode results on
pickup_blue_box (both chose lr 3e-2), and DPO's β and IPO's τ made no difference to the sweep
score there. A reason that fits: Adam's first update is about lr · sign(gradient), whatever the
loss's scale, and at g = g_ref DPO's and IPO's gradients are both a positive multiple of
-∇(log-ratio margin), so their first steps coincide; if the collapse guard (winners' per-step
log-prob falling by more than 1 nat) then stops the optimiser after that step, and validation
keeps it, the loss never mattered. This runs one iteration under the reproduce protocol's tuning
options for each loss setting at lr 3e-2, and DPO and IPO at 3e-3 as a control, on the same
rollouts (same task, seed and prompt), and compares the kept goals.

    python benchmarks/one_step_goals.py                 # pickup_blue_box, seed 0, 2 processes
    python benchmarks/one_step_goals.py --task pickup_red_ball --seed 1

Writes benchmarks/results/one_step_goals.json: per run the optimiser's stop reason, epochs run,
the epoch validation kept, the goal's largest difference from DPO's (β 0.6) at the same rate,
and the success on `--episodes` paired eval seeds per split.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

#: (name, learning rate, loss options): every loss setting of the ablation's grids at 3e-2, two at 3e-3
RUNS: list[tuple[str, float, dict[str, Any]]] = [
    ("DPO β 0.6", 3e-2, {"loss": "dpo", "beta": 0.6}),
    ("DPO β 0.1", 3e-2, {"loss": "dpo", "beta": 0.1}),
    ("DPO β 2", 3e-2, {"loss": "dpo", "beta": 2.0}),
    ("IPO τ 0.05", 3e-2, {"loss": "ipo", "ipo_tau": 0.05}),
    ("IPO τ 0.3", 3e-2, {"loss": "ipo", "ipo_tau": 0.3}),
    ("SLiC-HF δ 1", 3e-2, {"loss": "slic", "slic_delta": 1.0}),
    ("DPO β 0.6", 3e-3, {"loss": "dpo", "beta": 0.6}),
    ("IPO τ 0.3", 3e-3, {"loss": "ipo", "ipo_tau": 0.3}),
]


def run_one(task: str, seed: int, lr: float, options: dict[str, Any], episodes: int) -> dict[str, Any]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from goalbank.algorithm import tune
    from goalbank.bank.store import GoalBank
    from goalbank.config import TuneConfig
    from goalbank.registry import get_family
    from goalbank.reproduce.config import ReproduceConfig
    from goalbank.tasks import load_task

    spec = load_task(task)
    adapter = get_family(spec.family).build_adapter(spec)
    over = {**ReproduceConfig().tune_overrides(seed), "iterations": 1, "lr": lr, **options,
            "eval_episodes": episodes, "intermediate_eval_episodes": episodes}  # fmt: skip
    cfg = TuneConfig.resolve(dict(adapter.tuning_defaults), spec.tuning, over)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        bank = GoalBank(Path(tmp) / "bank")
        report = tune(spec, adapter, bank, cfg, log=lambda _m: None)
        goal = bank.get(f"{spec.name}:v{max(bank.versions(spec.name))}").goal.detach().flatten().tolist()
    it = report.iterations[0]
    final = report.evals[-1] if report.evals else report.baseline
    return {
        "lr": lr, "options": options, "outcome": it.get("outcome"), "n_rollouts": it.get("n_rollouts"),
        "n_success": it.get("n_success"), "pairs": it.get("pairs"),
        "stop_reason": it["optimize"].get("stop_reason"), "epochs_run": it["optimize"].get("epochs_run"),
        "kept_epoch": (it.get("checkpoint_selection") or {}).get("epoch"),
        "prompt": {s: float(np.mean(r.values)) for s, r in report.baseline.items()},
        "final": {s: float(np.mean(r.values)) for s, r in final.items()},
        "goal": goal, "seconds": round(time.perf_counter() - t0, 1),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="pickup_blue_box")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "one_step_goals.json")
    args = ap.parse_args()
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.processes) as pool:
        futures = [pool.submit(run_one, args.task, args.seed, lr, opts, args.episodes) for _, lr, opts in RUNS]
        rows = [{"name": name, **f.result()} for (name, _, _), f in zip(RUNS, futures, strict=True)]
    reference = {r["lr"]: np.asarray(r["goal"]) for r in rows if r["name"] == "DPO β 0.6"}
    for r in rows:
        g = np.asarray(r.pop("goal"))
        r["max_abs_diff_from_dpo_beta_0.6"] = float(np.abs(g - reference[r["lr"]]).max())
        print(f"{r['name']:>12} lr {r['lr']:g}: {r['stop_reason']} after {r['epochs_run']} epoch(s), kept epoch "
              f"{r['kept_epoch']}, id {r['prompt']['id']:.3f} -> {r['final']['id']:.3f}, ood {r['final']['ood']:.3f}, "
              f"max |goal - DPO β 0.6's| {r['max_abs_diff_from_dpo_beta_0.6']:.2e}")  # fmt: skip
    out = {"command": f"python benchmarks/one_step_goals.py --task {args.task} --seed {args.seed}",
           "task": args.task, "seed": args.seed, "episodes": args.episodes, "rows": rows,
           "seconds": round(time.perf_counter() - t0, 1)}  # fmt: skip
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
