"""`goalbank tune` says up front what it will cost: episodes per iteration, timed at the prompt's rate."""

from __future__ import annotations

from goalbank.adapters.babyai.adapter import BabyAIAdapter

from goalbank.budget import episode_budget
from goalbank.config import TuneConfig


def test_babyai_defaults_budget_and_its_time() -> None:
    cfg = TuneConfig.resolve(BabyAIAdapter)  # the shipped defaults, as `goalbank tune TASK` runs them
    b = episode_budget(cfg, splits=2, baseline_episodes=2000, baseline_seconds=20.0)
    # 300 rollouts + the gate's 2 x 300 + 1,000 stop-test episodes; at most 3,000 rollouts and
    # two 50-epoch blocks of (3 checkpoints + the best) x 300 validation episodes
    assert (b.per_iteration_low, b.per_iteration_high, b.evaluation) == (1900, 7000, 2000)
    assert b.seconds() == (19.0, 70.0)
    assert "at most 10 iterations of 1,900-7,000 episodes" in b.line() and "100 episodes/s" in b.line()
    fixed = episode_budget(TuneConfig.resolve(BabyAIAdapter, overrides={"stop_rule": "fixed", "iterations": 3}),
                           2, 2000, 0.1)
    assert fixed.per_iteration_low == 900 and fixed.episodes_per_second is None  # no stop test; too fast to time
    assert "episodes/s" not in fixed.line()
