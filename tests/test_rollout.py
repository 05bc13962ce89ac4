"""Collection: paired seeds, batch independence, workers, lossless records, resume."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from goalbank.adapters.toy.adapter import ToyAdapter
from goalbank.adapters.toy.env import Corridor, env_factory

from goalbank.errors import GoalbankError
from goalbank.pools import SerialEnvPool
from goalbank.pools.process import ProcessEnvPool
from goalbank.protocol import Trajectory, sample_categorical
from goalbank.records import RolloutSet, episode_from_bytes, episode_to_bytes
from goalbank.rollout import action_generator, collect

ROOT = Path(__file__).resolve().parents[1]
FACTORY = env_factory(None, {"length": 11, "slip": 0.25})


def _run(adapter: ToyAdapter, pool, seeds, goal=None, **kw):
    goal = torch.tensor([0.45, 0.2, 0, 0, 0, 0, 0, 0]) if goal is None else goal
    return collect(
        adapter, pool, goal, seeds, max_steps=20, scenario="id", goal_ref="test", salt="eval", **kw
    )


def test_sample_categorical_uses_one_rng_per_row() -> None:
    logits = torch.randn(5, 4)
    a = sample_categorical(logits, [torch.Generator().manual_seed(i) for i in range(5)])
    b = sample_categorical(logits[2:3], [torch.Generator().manual_seed(2)])
    assert a[2] == b[0]  # a row's draw does not depend on the other rows
    assert torch.equal(sample_categorical(logits, None), logits.argmax(-1))
    counts = torch.bincount(
        torch.stack(
            [
                sample_categorical(torch.tensor([[0.0, 0.0, 10.0, 0.0]]), [torch.Generator().manual_seed(s)])[
                    0
                ]
                for s in range(200)
            ]
        ),
        minlength=4,
    )
    assert counts[2] > 190


def test_same_seeds_same_results_whatever_the_batch_size() -> None:
    adapter = ToyAdapter()
    seeds = list(range(100, 140))
    t1, o1 = _run(adapter, SerialEnvPool(FACTORY, 1), seeds)
    t8, o8 = _run(adapter, SerialEnvPool(FACTORY, 8), seeds)
    _, o8b = _run(adapter, SerialEnvPool(FACTORY, 8), seeds)
    assert (
        [(o.success, o.length) for o in o1]
        == [(o.success, o.length) for o in o8]
        == [(o.success, o.length) for o in o8b]
    )
    for a, b in zip(t1, t8, strict=True):
        assert np.array_equal(a.actions["action"], b.actions["action"]) and np.array_equal(
            a.obs["pos"], b.obs["pos"]
        )
    assert len({o.success for o in o1}) == 2  # the test exercises both outcomes


def test_different_salt_gives_different_action_noise() -> None:
    g1 = action_generator(5, "eval")
    g2 = action_generator(5, "train-0-1")
    assert torch.rand(4, generator=g1).tolist() != torch.rand(4, generator=g2).tolist()
    assert (
        torch.rand(4, generator=action_generator(5, "eval")).tolist()
        == torch.rand(4, generator=action_generator(5, "eval")).tolist()
    )


def test_process_workers_match_in_process() -> None:
    adapter = ToyAdapter()
    seeds = list(range(60))
    _, serial = _run(adapter, SerialEnvPool(FACTORY, 6), seeds)
    pool = ProcessEnvPool(FACTORY, 6, workers=2)
    try:
        _, procs = _run(adapter, pool, seeds)
    finally:
        pool.close()
    assert [(o.seed, o.success, o.length, o.ret) for o in serial] == [
        (o.seed, o.success, o.length, o.ret) for o in procs
    ]


def test_episode_records_are_lossless(tmp_path: Path) -> None:
    traj = Trajectory(
        id="id-7",
        obs={
            "image": np.random.default_rng(0).integers(0, 255, (5, 7, 7, 3), dtype=np.uint8),
            "dir": np.arange(5, dtype=np.int64),
        },
        actions={"buttons": np.arange(5, dtype=np.int64), "camera": np.full(5, 60, np.int64)},
        rewards=np.array([0, 0, 0, 0, 1], np.float32),
        success=True,
        seed=7,
        scenario="id",
        goal_ref="obsidian:v2",
        info={"biome": "plains"},
    )
    back = episode_from_bytes(episode_to_bytes(traj), "x")
    for k in traj.obs:
        assert back.obs[k].dtype == traj.obs[k].dtype and np.array_equal(back.obs[k], traj.obs[k])
    for k in traj.actions:
        assert np.array_equal(back.actions[k], traj.actions[k])
    assert (back.id, back.seed, back.success, back.goal_ref, back.info) == (
        "id-7",
        7,
        True,
        "obsidian:v2",
        {"biome": "plains"},
    )
    with pytest.raises(GoalbankError, match="unreadable episode record"):
        episode_from_bytes(episode_to_bytes(traj)[:-7], "damaged.safetensors")


def test_rollout_set_refuses_mixing_goals(tmp_path: Path) -> None:
    rs = RolloutSet(tmp_path / "set")
    rs.open(
        {
            "task": "t",
            "split": "train",
            "adapter": "toy",
            "policy_fingerprint": "fp",
            "max_steps": 20,
            "sample_salt": "s",
        },
        torch.zeros(8),
    )
    rs.open(
        {
            "task": "t",
            "split": "train",
            "adapter": "toy",
            "policy_fingerprint": "fp",
            "max_steps": 20,
            "sample_salt": "s",
        },
        torch.zeros(8),
    )  # same goal: fine (resume)
    with pytest.raises(GoalbankError, match="different goal_sha256"):
        rs.open(
            {
                "task": "t",
                "split": "train",
                "adapter": "toy",
                "policy_fingerprint": "fp",
                "max_steps": 20,
                "sample_salt": "s",
            },
            torch.ones(8),
        )


COLLECTOR = """
import sys, time, torch
from goalbank.adapters.toy.adapter import ToyAdapter
from goalbank.adapters.toy.env import env_factory
from goalbank.records import RolloutSet
from goalbank.pools import SerialEnvPool
from goalbank.rollout import collect
out = RolloutSet(sys.argv[1])
goal = torch.tensor([0.45, 0.2, 0, 0, 0, 0, 0, 0])
out.open({"task": "t", "split": "train", "adapter": "toy", "policy_fingerprint": "fp", "max_steps": 20,
          "sample_salt": "eval"}, goal)
ran = []
def progress(k):
    ran.append(k)
    if len(ran) == int(sys.argv[2]):
        print("interrupting", flush=True)
        import os; os.kill(os.getpid(), 9)
trajs, _ = collect(ToyAdapter(), SerialEnvPool(env_factory(None, {"length": 11, "slip": 0.25}), 4), goal,
                   list(range(50)), max_steps=20, scenario="train", goal_ref="t", salt="eval", out=out,
                   progress=progress)
print("ran", sum(ran), "returned", len(trajs))
"""


def test_interrupted_collection_resumes_without_redoing_episodes(tmp_path: Path) -> None:
    out_dir = tmp_path / "rollouts"
    r = subprocess.run(
        [sys.executable, "-c", COLLECTOR, str(out_dir), "20"], capture_output=True, text=True, cwd=ROOT
    )
    assert r.returncode == -9 and "interrupting" in r.stdout
    rs = RolloutSet(out_dir)
    first = rs.done_seeds()
    assert 15 <= len(first) <= 20  # whole episodes only, written as they ended
    stamps = {s: (out_dir / "episodes" / f"{s}.safetensors").stat().st_mtime_ns for s in first}
    r = subprocess.run(
        [sys.executable, "-c", COLLECTOR, str(out_dir), "-1"], capture_output=True, text=True, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr
    assert "returned 50" in r.stdout
    assert rs.done_seeds() == set(range(50))
    assert all((out_dir / "episodes" / f"{s}.safetensors").stat().st_mtime_ns == t for s, t in stamps.items())
    # resumed episodes are identical to an uninterrupted collection
    _, full = collect(
        ToyAdapter(),
        SerialEnvPool(FACTORY, 4),
        torch.tensor([0.45, 0.2, 0, 0, 0, 0, 0, 0]),
        list(range(50)),
        max_steps=20,
        scenario="train",
        goal_ref="t",
        salt="eval",
    )
    assert [(t.seed, t.success, t.length) for t in rs.load()] == [(o.seed, o.success, o.length) for o in full]


def test_corridor_is_a_real_env() -> None:
    env = Corridor(length=5, slip=0.0)
    obs, _ = env.reset(seed=1)
    pos = obs["pos"]
    _, r, term, _, info = env.step(1)
    assert env.pos == pos + 1 and r == float(info["success"]) and term == (env.pos in (0, 4))


def test_pipelined_collection_gives_exactly_the_sequential_episodes(monkeypatch) -> None:
    """Two half-pools with the policy in a background thread: every episode (actions, rewards,
    outcome) is the one the plain loop produces, since an episode depends on its seed alone."""
    import goalbank.rollout as rollout
    from goalbank.envs import env_factory
    from goalbank.pools import make_pool
    from goalbank.registry import get_family
    from goalbank.tasks import load_task

    spec = load_task("pickup_blue_box")
    adapter = get_family("babyai").build_adapter(spec, {})
    goal = adapter.initial_goal(spec.prompt)

    def run(pipelined: bool):
        monkeypatch.setattr(rollout, "pipelines", lambda *a: pipelined)
        pool = make_pool(env_factory(spec, "train", adapter), 16)
        try:
            return rollout.collect(adapter, pool, goal, list(range(48)), max_steps=spec.max_steps,
                                   scenario="train", goal_ref="p", salt="t")
        finally:
            pool.close()

    (seq, seq_out), (pipe, pipe_out) = run(False), run(True)
    assert [(o.seed, o.success, o.length) for o in seq_out] == [(o.seed, o.success, o.length) for o in pipe_out]
    for a, b in zip(seq, pipe, strict=True):
        assert np.array_equal(a.actions["action"], b.actions["action"]) and np.array_equal(a.rewards, b.rewards)
        assert np.array_equal(a.obs["image"], b.obs["image"])
