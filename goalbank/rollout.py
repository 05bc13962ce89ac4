"""Collecting episodes: vectorised environments, batched policy inference, paired seeds.

Every episode is defined by its seed alone: the environment is reset with it, and its actions
are sampled from an RNG seeded from it (plus a salt naming the purpose, e.g. "eval"). Which
other episodes share a batch therefore never changes an episode, so two goals evaluated on
the same seeds are compared on exactly paired draws.

Collection runs over any `EnvPool` (goalbank.protocol; the kinds live in goalbank.pools) and
never depends on the evaluator.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from goalbank.errors import GoalbankError
from goalbank.protocol import PolicyAdapter, Trajectory
from goalbank.records import RolloutSet
from goalbank.threads import ThreadChooser, restored_threads


def action_generator(seed: int, salt: str) -> torch.Generator:
    """The action-sampling RNG of one episode: a function of (seed, salt) only."""
    digest = hashlib.sha256(f"{salt}:{seed}".encode()).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest[:8], "little") & ((1 << 63) - 1))


@dataclass
class Outcome:
    """What evaluation keeps of an episode."""

    seed: int
    success: bool
    ret: float
    length: int


@dataclass
class RunningEpisode:
    """One episode in progress in an env slot."""

    seed: int
    generator: torch.Generator
    obs: list[dict[str, np.ndarray]] = field(default_factory=list)
    actions: list[dict[str, np.ndarray]] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    success: bool = False

    def to_trajectory(self, scenario: str, goal_ref: str) -> Trajectory:
        return Trajectory(
            id=f"{scenario}-{self.seed}",
            obs={k: np.stack([o[k] for o in self.obs]) for k in self.obs[0]},
            actions={k: np.stack([a[k] for a in self.actions]) for k in self.actions[0]},
            rewards=np.asarray(self.rewards, dtype=np.float32),
            success=self.success,
            seed=self.seed,
            scenario=scenario,
            goal_ref=goal_ref,
        )


@dataclass
class CollectRequest:
    """What to collect: the episodes' seeds and how they are named, sampled and kept."""

    seeds: list[int]
    max_steps: int
    scenario: str
    goal_ref: str
    salt: str
    deterministic: bool = False
    record: bool = True


class SlotRunner:
    """Keeps every env slot busy with the next seed, and batches the policy over the slots."""

    def __init__(self, adapter: PolicyAdapter, pool: Any, goal: torch.Tensor, req: CollectRequest,
                 threads: ThreadChooser | None = None) -> None:
        self.adapter, self.pool, self.goal, self.req = adapter, pool, goal.detach(), req
        self.threads = threads or ThreadChooser.for_rollouts(getattr(pool, "workers", 0))
        n = pool.num_envs
        self.state = adapter.initial_state(n)
        self.running: list[RunningEpisode | None] = [None] * n
        self.obs_now: list[dict[str, np.ndarray] | None] = [None] * n

    def start(self, slot: int, seed: int) -> None:
        self.running[slot] = RunningEpisode(seed, action_generator(seed, self.req.salt))
        self.obs_now[slot] = self.adapter.preprocess(self.pool.reset(slot, seed))
        self.state = self.adapter.reset_state(self.state, slot)

    def busy(self) -> bool:
        return any(r is not None for r in self.running)

    def step(self) -> list[tuple[int, RunningEpisode]]:
        """Act in every busy slot and step the pool; returns the (slot, episode) pairs that ended."""
        a = self.adapter
        dummy = next(o for o in self.obs_now if o is not None)  # idle slots get a copy, never used
        batch = {k: np.stack([(o if o is not None else dummy)[k] for o in self.obs_now]) for k in dummy}
        gens = None
        if not self.req.deterministic:
            gens = [r.generator if r is not None else torch.Generator() for r in self.running]
        with self.threads.step():
            out = a.act(batch, self.state, self.goal, gens)
        self.state = out.state
        res = self.pool.step([a.env_action(out.actions, i) if r else None for i, r in enumerate(self.running)])
        ended = []
        for i, r in enumerate(self.running):
            if r is None:
                continue
            if self.req.record:
                r.obs.append(self.obs_now[i])
                r.actions.append({k: v[i] for k, v in out.actions.items()})
            r.rewards.append(float(res.rewards[i]))
            r.success = r.success or bool(res.infos[i].get("success", res.rewards[i] > 0))
            if res.terminated[i] or res.truncated[i] or len(r.rewards) >= self.req.max_steps:
                ended.append((i, r))
                self.running[i], self.obs_now[i] = None, None
            else:
                self.obs_now[i] = a.preprocess(res.obs[i])
        return ended


def without_frames(traj: Trajectory) -> Trajectory:
    """The trajectory minus its observations (the records on disk keep them)."""
    import dataclasses

    return dataclasses.replace(traj, obs={})


def collect(
    adapter: PolicyAdapter,
    pool: Any,
    goal: torch.Tensor,
    seeds: Sequence[int],
    *,
    max_steps: int,
    scenario: str,
    goal_ref: str,
    salt: str,
    deterministic: bool = False,
    record: bool = True,
    out: RolloutSet | None = None,
    progress: Callable[[int], None] | None = None,
    keep_frames: bool = True,
) -> tuple[list[Trajectory], list[Outcome]]:
    """Run one episode per seed with `goal`, batching inference over the pool's slots.

    With `out`, episodes already recorded there are loaded instead of re-run (resume), and
    each new episode is written as soon as it ends. `progress(k)` is called as k episodes end.
    With `keep_frames=False` (and `out`), the returned trajectories keep actions, rewards and
    outcome but not their observations, which live only in the records (goalbank.streaming).
    """
    if not keep_frames and out is None:
        raise GoalbankError("keep_frames=False needs a RolloutSet to keep the frames in", hint="pass out=...")
    req = CollectRequest(list(seeds), max_steps, scenario, goal_ref, salt, deterministic, record)
    if len(set(req.seeds)) != len(req.seeds):
        raise GoalbankError("duplicate seeds in a collection", hint="each episode is identified by its seed")
    done: dict[int, Trajectory] = {}
    if out is not None:
        done = {t.seed: t if keep_frames else without_frames(t)
                for t in out.load(sorted(out.done_seeds() & set(req.seeds)))}
        if progress and done:
            progress(len(done))
    outcomes = {s: Outcome(s, t.success, t.ret, t.length) for s, t in done.items()}
    queue = [s for s in reversed(req.seeds) if s not in done]
    runner = SlotRunner(adapter, pool, goal, req)
    for slot in range(min(pool.num_envs, len(queue))):
        runner.start(slot, queue.pop())
    with torch.no_grad(), restored_threads():
        while runner.busy():
            for slot, ep in runner.step():
                ret = float(np.asarray(ep.rewards, dtype=np.float32).sum())  # as Trajectory.ret sums it
                outcomes[ep.seed] = Outcome(ep.seed, ep.success, ret, len(ep.rewards))
                if record:
                    done[ep.seed] = ep.to_trajectory(scenario, goal_ref)
                    if out is not None:
                        out.write(done[ep.seed])
                        if not keep_frames:
                            done[ep.seed] = without_frames(done[ep.seed])
                if progress:
                    progress(1)
                if queue:
                    runner.start(slot, queue.pop())
    return [done[s] for s in req.seeds if s in done], [outcomes[s] for s in req.seeds]
