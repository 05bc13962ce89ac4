"""From a bank to a policy acting: `goalbank.run_episode` and `goalbank.adapters.load`."""

from __future__ import annotations

from pathlib import Path

import pytest

import goalbank
from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.config import TuneConfig
from goalbank.errors import GoalbankError, IncompatibleGoalError
from goalbank.evaluate import evaluate_goal
from goalbank.tasks import load_task

SMALL = {"iterations": 1, "stop_rule": "fixed", "start_from": "prompt", "rollouts": 120, "pairs": 30,
         "epochs": 10, "eval_episodes": 40, "preflight_episodes": 0, "val_episodes": 40}


@pytest.fixture(scope="module")
def bank(tmp_path_factory) -> GoalBank:
    import goalbank.adapters

    gb = GoalBank(tmp_path_factory.mktemp("episode") / "bank")
    adapter = goalbank.adapters.load("toy")
    tune(load_task("toy_right"), adapter, gb, TuneConfig.resolve(adapter, overrides=SMALL), tag="prod",
         log=lambda m: None)
    return gb


def test_an_episode_is_the_one_eval_scored_at_that_index(bank: GoalBank) -> None:
    record = bank.get("toy_right@prod")
    adapter = goalbank.load_policy("toy_right@prod", bank)
    scored = evaluate_goal(adapter, load_task("toy_right"), record.goal, "ood", 6)
    for i in range(6):
        ep = goalbank.run_episode("toy_right@prod", bank.root, split="ood", index=i)
        assert ep.ref == record.ref and ep.seed == scored.seeds[i]
        assert float(ep.success) == scored.values[i] and ep.length == len(ep.trajectory.rewards) >= 1
        assert ep.trajectory.obs["pos"].shape[0] == ep.length  # what the policy saw, step by step


def test_run_episode_refuses_what_it_cannot_run(bank: GoalBank, tmp_path: Path) -> None:
    with pytest.raises(GoalbankError, match="no split 'hard'") as e:
        goalbank.run_episode("toy_right@prod", bank, split="hard")
    assert "id, ood" in e.value.hint
    with pytest.raises(GoalbankError, match="outside split 'id'"):
        goalbank.run_episode("toy_right@prod", bank, index=10**9)
    other = goalbank.adapters.load("toy", seed=1)  # other frozen weights than the goal was tuned for
    with pytest.raises(IncompatibleGoalError):
        goalbank.run_episode("toy_right@prod", bank, policy=other)


def test_adapters_load_builds_the_shipped_babyai_policy() -> None:
    pytest.importorskip("minigrid")
    from goalbank.adapters.babyai.adapter import BabyAIAdapter

    adapter = goalbank.adapters.load("babyai")
    assert isinstance(adapter, BabyAIAdapter) and adapter.fingerprint == BabyAIAdapter().fingerprint
