"""`goalbank tune` says up front what it will cost: episodes per iteration, timed at the prompt's rate."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from goalbank.adapters.babyai.adapter import BabyAIAdapter
from goalbank.adapters.toy.adapter import ToyAdapter
from rich.progress import Progress

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.budget import episode_budget
from goalbank.config import TuneConfig
from goalbank.tasks import load_task


def test_babyai_defaults_budget_and_its_time() -> None:
    cfg = TuneConfig.resolve(BabyAIAdapter)  # the shipped defaults, as `goalbank tune TASK` runs them
    b = episode_budget(cfg, splits=2, val_episodes=300, baseline_episodes=2000, baseline_seconds=20.0)
    # at least: 300 rollouts and block 1's 3 spaced checkpoints x 300; at most: 3,000 rollouts,
    # two blocks of (3 checkpoints + the best) x 300 plus the first reference, and the stop test's
    # two goals x 1,000; held out: 1,000 for the final goal and 200 for each earlier iteration, per split
    assert (b.per_iteration_low, b.per_iteration_high, b.evaluation) == (1200, 7700, 5600)
    assert b.seconds() == (12.0, 77.0)
    assert "at most 10 iterations of 1,200-7,700 episodes" in b.line() and "100 episodes/s" in b.line()
    resumed = episode_budget(cfg, 2, 300, 2000, None)  # a baseline read back from the run folder
    assert resumed.episodes_per_second is None and "episodes/s" not in resumed.line()


class CountingProgress(Progress):
    """Records every phase's episode count, as the engine announces it."""

    def __init__(self) -> None:
        super().__init__(disable=True)
        self.totals: list[tuple[str, int]] = []

    def add_task(self, description: str, *args: Any, total: float | None = 100.0, **kw: Any) -> Any:
        self.totals.append((description, int(total or 0)))
        return super().add_task(description, *args, total=total, **kw)


@pytest.mark.parametrize("select", ["validation", "heldout_loss"])
def test_an_iteration_runs_within_the_announced_bounds(tmp_path: Path, select: str) -> None:
    adapter = ToyAdapter()
    over = {"iterations": 1, "stop_rule": "significance", "stop_episodes": 100, "start_from": "prompt",
            "rollouts": 100, "min_winners": 0, "pairs": 30, "epochs": 10, "max_epochs": 20, "checkpoints": 3,
            "checkpoint_select": select, "val_episodes": 50, "eval_episodes": 60, "preflight_episodes": 0}
    cfg = TuneConfig.resolve(adapter, overrides=over)
    progress = CountingProgress()
    report = tune(load_task("toy_right"), adapter, GoalBank(tmp_path / "bank"), cfg, progress=progress,
                  log=lambda m: None)
    ran = sum(n for d, n in progress.totals if d.startswith("rollouts") or "[val]" in d)
    b = report.budget
    assert b["per_iteration_low"] <= ran <= b["per_iteration_high"], (ran, b, progress.totals)
    held_out = sum(n for d, n in progress.totals if d.startswith("eval iter"))
    assert 0 < held_out <= b["evaluation"]
