"""The sweeps the method comparisons share: a goal method over the goal learning-rate grid
(experiment 2's cells, reused by 4, 5 and 7 for PGT), and a weight method over its own grid,
each chosen the same way (final success on fresh validation seeds) and each grid extended past
an edge the sweep chooses (`lr_sweep`).
"""

from __future__ import annotations

from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.runs import Runner, best_of_sweep, final_stage, lr_sweep


def sweep_scores(runs: list[dict[str, Any]]) -> dict[str, float]:
    """Each run's score on the sweep seeds, keyed by its learning rate (as text, as JSON keeps it)."""
    return {str(r["lr"]): r["sweep_score"] for r in runs}


def goal_sweep(runner: Runner, cells: CellStore, task: str, seed: int, loss: str, **over: Any) -> dict[str, Any]:
    """The goal method's runs over the learning-rate grid, and the sweep's choice."""
    runs = lr_sweep(lambda lr: runner.goal_cell(cells, task, seed, loss=loss, lr=lr, **over), runner.cfg.goal_lrs,
                    runner.reverse)
    return {"sweep": sweep_scores(runs), "chosen": best_of_sweep(runs)}


def pgt_sweep(runner: Runner, cells: CellStore, task: str, seed: int) -> dict[str, Any]:
    """PGT's sweep (DPO on the goal), the one every comparison with a weight method shares."""
    return goal_sweep(runner, cells, task, seed, "dpo")


def by_rate(by_lr: dict[str, Any]) -> list[tuple[float, Any]]:
    """A dict keyed by learning rate (as text, as JSON keeps it), in rate order."""
    return sorted((float(lr), v) for lr, v in by_lr.items())


def sweep_text(sweep: dict[str, float]) -> str:
    """A sweep as the report prints it: each learning rate and its score on the sweep seeds."""
    return ", ".join(f"{lr:g}: {s:.3f}" for lr, s in by_rate(sweep))


def method_choice(runner: Runner, cells: CellStore, task: str, seed: int, method: str,
                  lrs: tuple[float, ...]) -> dict[str, Any]:
    runs = lr_sweep(lambda lr: runner.weights_cell(cells, task, seed, method, lr), lrs, runner.reverse)
    chosen = best_of_sweep(runs)
    return {"final": final_stage(chosen), "lr": chosen["lr"], "parameters": chosen["trainable_parameters"],
            "sweep": sweep_scores(runs),
            "by_lr": {str(r["lr"]): final_stage(r) for r in runs}}  # fmt: skip


__all__ = ["by_rate", "goal_sweep", "method_choice", "pgt_sweep", "sweep_scores", "sweep_text"]
