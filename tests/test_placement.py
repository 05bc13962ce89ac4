"""-O device / -O dtype: every adapter runs where it is told, and placement is not identity."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.config import TuneConfig
from goalbank.envs import env_factory
from goalbank.errors import GoalbankError
from goalbank.logprobs import TrajectoryLogProbs
from goalbank.placement import Placement
from goalbank.pools import make_pool
from goalbank.registry import get_family
from goalbank.rollout import collect
from goalbank.tasks import load_task
from goalbank.trainables import GoalTrainable
from tests.conftest import bank_state, run_cli


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_asking_for_a_gpu_without_one_is_a_clear_error_before_anything_runs(tmp_path: Path) -> None:
    bank = tmp_path / "bank"
    GoalBank(bank)
    before = bank_state(bank)
    r = run_cli("tune", "toy_right", "-O", "device=cuda", bank=bank)
    assert r.returncode == 2, r.stderr
    assert "CUDA is not available" in r.stderr and "Traceback" not in r.stderr
    assert "CPU is the default" in r.stderr
    assert bank_state(bank) == before


def test_an_unknown_dtype_names_the_choices() -> None:
    with pytest.raises(GoalbankError, match="unknown dtype 'fp8'") as e:
        Placement.from_options({"dtype": "fp8"})
    assert "bfloat16" in e.value.hint


def test_babyai_in_bfloat16_is_the_same_policy_and_tunes_a_float32_goal() -> None:
    spec = load_task("pickup_blue_box")
    fam = get_family("babyai")
    ref, low = fam.build_adapter(spec, {}), fam.build_adapter(spec, {"dtype": "bfloat16"})
    assert low.placement.dtype == torch.bfloat16 and all(
        p.dtype == torch.bfloat16 for p in low.policy.parameters()
    )
    assert low.fingerprint == ref.fingerprint  # where a policy runs is not which policy it is
    assert low.build_options == {"dtype": "bfloat16"}
    goal = ref.initial_goal(spec.prompt)
    pool = make_pool(env_factory(spec, "train", low), 8)
    try:
        trajs, _ = collect(low, pool, goal, list(range(8)), max_steps=spec.max_steps, scenario="train",
                           goal_ref="prompt", salt="t")
    finally:
        pool.close()
    assert len(trajs) == 8
    exact = TrajectoryLogProbs(ref, trajs, 8, normalize=False)(goal)
    trainable = GoalTrainable(low, goal, TuneConfig.resolve(low))
    approx = trainable.logps(TrajectoryLogProbs(low, trajs, 8, normalize=False))
    assert approx.dtype == torch.float32
    per_step = (approx.detach() - exact).abs() / torch.tensor([t.length for t in trajs])
    assert float(per_step.max()) < 0.1  # bfloat16 rounding, not another policy
    approx.sum().backward()
    assert trainable.goal.grad is not None and trainable.goal.dtype == torch.float32
    assert trainable.snapshot().device.type == "cpu"


def test_a_goal_tuned_in_float64_is_stored_as_float32_and_records_its_placement(tmp_path: Path) -> None:
    spec = load_task("toy_right")
    adapter = get_family("toy").build_adapter(spec, {"dtype": "float64"})
    cfg = TuneConfig.resolve(adapter, overrides={"stop_rule": "fixed", "iterations": 1, "rollouts": 60, "epochs": 5,
                                                 "eval_episodes": 40, "val_episodes": 20, "preflight_episodes": 0,
                                                 "start_from": "prompt", "envs": 8})
    bank = GoalBank(tmp_path / "bank")
    tune(spec, adapter, bank, cfg, log=lambda m: None)
    rec = bank.get("toy_right")
    assert rec.goal.dtype == torch.float32
    assert rec.meta.config["adapter_options"] == {"dtype": "float64"}
    assert rec.meta.policy_fingerprint == get_family("toy").build_adapter(spec, {}).fingerprint
