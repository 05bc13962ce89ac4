"""Shared by experiments 4 and 7: a weight-training baseline against PGT, both swept.

PGT's learning rate comes from the DPO sweep of experiment 2 (the same cells); each weight
method's from its own grid, chosen the same way (final success on fresh validation seeds).
"""

from __future__ import annotations

from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.runs import Runner, best_of_sweep, final_stage


def pgt_choice(runner: Runner, cells: CellStore, task: str, seed: int) -> dict[str, Any]:
    runs = [runner.goal_cell(cells, task, seed, loss="dpo", lr=lr) for lr in runner.cfg.goal_lrs]
    return best_of_sweep(runs)


def method_choice(runner: Runner, cells: CellStore, task: str, seed: int, method: str,
                  lrs: tuple[float, ...]) -> dict[str, Any]:
    runs = [runner.weights_cell(cells, task, seed, method, lr) for lr in lrs]
    chosen = best_of_sweep(runs)
    return {"final": final_stage(chosen), "lr": chosen["lr"], "parameters": chosen["trainable_parameters"],
            "sweep": {str(r["lr"]): r["sweep_score"] for r in runs},
            "by_lr": {str(r["lr"]): final_stage(r) for r in runs}}  # fmt: skip


__all__ = ["method_choice", "pgt_choice"]
