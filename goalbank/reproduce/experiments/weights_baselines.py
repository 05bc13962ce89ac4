"""The sweeps the method comparisons share: a goal method over the goal learning-rate grid
(experiment 2's cells, reused by 4, 5 and 7 for PGT), and a weight method over its own grid,
each chosen the same way (final success on fresh validation seeds).
"""

from __future__ import annotations

from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.runs import Runner, best_of_sweep, final_stage


def goal_sweep(runner: Runner, cells: CellStore, task: str, seed: int, loss: str, **over: Any) -> dict[str, Any]:
    """The goal method's runs over the learning-rate grid, and the sweep's choice."""
    runs = [runner.goal_cell(cells, task, seed, loss=loss, lr=lr, **over) for lr in runner.cfg.goal_lrs]
    return {"sweep": {str(r["lr"]): r["sweep_score"] for r in runs}, "chosen": best_of_sweep(runs)}


def pgt_choice(runner: Runner, cells: CellStore, task: str, seed: int) -> dict[str, Any]:
    return goal_sweep(runner, cells, task, seed, "dpo")["chosen"]


def method_choice(runner: Runner, cells: CellStore, task: str, seed: int, method: str,
                  lrs: tuple[float, ...]) -> dict[str, Any]:
    runs = [runner.weights_cell(cells, task, seed, method, lr) for lr in lrs]
    chosen = best_of_sweep(runs)
    return {"final": final_stage(chosen), "lr": chosen["lr"], "parameters": chosen["trainable_parameters"],
            "sweep": {str(r["lr"]): r["sweep_score"] for r in runs},
            "by_lr": {str(r["lr"]): final_stage(r) for r in runs}}  # fmt: skip


__all__ = ["goal_sweep", "method_choice", "pgt_choice"]
