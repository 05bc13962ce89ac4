"""Log-probs streamed from the rollout records equal the in-memory ones, values and gradients."""

from __future__ import annotations

from pathlib import Path

import torch

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.config import TuneConfig
from goalbank.envs import env_factory
from goalbank.logprobs import TrajectoryLogProbs
from goalbank.pools import make_pool
from goalbank.records import RolloutSet
from goalbank.registry import get_family
from goalbank.rollout import collect
from goalbank.streaming import StreamedLogProbs
from goalbank.tasks import load_task


def test_streamed_log_probs_and_gradients_match_the_in_memory_ones(tmp_path: Path) -> None:
    spec = load_task("pickup_yellow_key")
    adapter = get_family("babyai").build_adapter(spec, {})
    goal = adapter.initial_goal(spec.prompt)
    rollouts = RolloutSet(tmp_path / "rollouts")
    rollouts.open({"task": spec.name}, goal)
    pool = make_pool(env_factory(spec, "train", adapter), 8)
    try:
        light, _ = collect(adapter, pool, goal, list(range(12)), max_steps=spec.max_steps, scenario="train",
                           goal_ref="prompt", salt="t", out=rollouts, keep_frames=False)
    finally:
        pool.close()
    assert all(not t.obs for t in light)  # the frames live only on disk
    full = rollouts.load([t.seed for t in light])
    weights = torch.linspace(-1, 1, 12)

    def value_and_grad(lp):
        g = goal.clone().requires_grad_(True)
        v = lp(g)
        (v * weights).sum().backward()
        return v.detach(), g.grad

    v_mem, g_mem = value_and_grad(TrajectoryLogProbs(adapter, full, 256, normalize=False))
    streamed = StreamedLogProbs(adapter, rollouts, [t.seed for t in light], chunk=5, normalize=False,
                                lengths=[t.length for t in light])
    assert len(streamed.chunks) == 3
    v_st, g_st = value_and_grad(streamed)
    torch.testing.assert_close(v_st, v_mem, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(g_st, g_mem, atol=1e-4, rtol=1e-4)
    cached = sorted((rollouts.root / "feature-cache").glob("*.pt"))
    assert len(cached) == 3  # one feature file per chunk, read back on the next pass
    again, _ = value_and_grad(streamed)
    torch.testing.assert_close(again, v_st)


def test_a_streamed_tune_stores_the_same_goal(tmp_path: Path) -> None:
    spec = load_task("toy_right")
    adapter = get_family("toy").build_adapter(spec, {})
    base = {"stop_rule": "fixed", "iterations": 1, "rollouts": 80, "epochs": 8, "eval_episodes": 40,
            "val_episodes": 20, "preflight_episodes": 0, "start_from": "prompt", "envs": 8, "logp_batch": 16}
    goals = []
    for stream in (False, True):
        bank = GoalBank(tmp_path / f"bank-{stream}")
        tune(spec, adapter, bank, TuneConfig.resolve(adapter, overrides={**base, "stream_logps": stream}),
             log=lambda m: None)
        goals.append(bank.get("toy_right").goal)
    torch.testing.assert_close(goals[1], goals[0], atol=1e-4, rtol=1e-4)
