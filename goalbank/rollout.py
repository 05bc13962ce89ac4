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
from goalbank.pools.slot_group import SlotGroup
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
        return self.advance(self.decide())

    def decide(self) -> Any:
        """The policy's actions for every busy slot (this may run in a background thread)."""
        dummy = next(o for o in self.obs_now if o is not None)  # idle slots get a copy, never used
        batch = {k: np.stack([(o if o is not None else dummy)[k] for o in self.obs_now]) for k in dummy}
        gens = None
        if not self.req.deterministic:
            gens = [r.generator if r is not None else torch.Generator() for r in self.running]
        with torch.no_grad(), self.threads.step():
            return self.adapter.act(batch, self.state, self.goal, gens)

    def advance(self, out: Any) -> list[tuple[int, RunningEpisode]]:
        """Step the pool with `out`'s actions; returns the (slot, episode) pairs that ended."""
        a = self.adapter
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


def run_sequential(runner: SlotRunner, on_end: Callable[[SlotRunner, int, RunningEpisode], None]) -> None:
    while runner.busy():
        for slot, ep in runner.step():
            on_end(runner, slot, ep)


def run_pipelined(a: SlotRunner, b: SlotRunner, on_end: Callable[[SlotRunner, int, RunningEpisode], None]) -> None:
    """Two halves of one in-process pool: while one half's environments step in this thread,
    the policy acts for the other half in a background thread (torch releases the GIL inside
    its kernels), so the policy's time hides behind the simulator's on a second core."""
    from concurrent.futures import ThreadPoolExecutor

    def advance(r: SlotRunner, out: Any) -> None:
        for slot, ep in r.advance(out):
            on_end(r, slot, ep)

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="goalbank-policy") as policy:
        pending_b = b.decide() if b.busy() else None
        while a.busy() or b.busy() or pending_b is not None:
            fut_a = policy.submit(a.decide) if a.busy() else None
            if pending_b is not None:
                advance(b, pending_b)
            pending_a = fut_a.result() if fut_a is not None else None
            fut_b = policy.submit(b.decide) if b.busy() else None
            if pending_a is not None:
                advance(a, pending_a)
            pending_b = fut_b.result() if fut_b is not None else None


def pipelines(adapter: PolicyAdapter, pool: Any, n_seeds: int) -> bool:
    """Pipelining pays with an in-process pool, an adapter whose `act` may run in a second
    thread, a spare core, and enough episodes to keep both halves busy."""
    from goalbank.threads import usable_cores

    return (getattr(adapter, "concurrent_act", False) and getattr(pool, "workers", 0) == 0
            and pool.num_envs >= 8 and n_seeds >= pool.num_envs and usable_cores() >= 2)


def make_runners(adapter: PolicyAdapter, pool: Any, goal: torch.Tensor, req: CollectRequest,
                 n_seeds: int) -> list[SlotRunner]:
    """Two half-pool runners when pipelining pays (`pipelines`), else one over the whole pool."""
    if not pipelines(adapter, pool, n_seeds):
        return [SlotRunner(adapter, pool, goal, req)]
    half = pool.num_envs // 2  # the policy thread uses one intra-op thread: the other core steps envs
    return [SlotRunner(adapter, SlotGroup(pool, range(lo, hi)), goal, req, ThreadChooser((1,)))
            for lo, hi in ((0, half), (half, pool.num_envs))]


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

    def on_end(runner: SlotRunner, slot: int, ep: RunningEpisode) -> None:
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

    with restored_threads(), adapter.rollout_session(goal.detach()):
        runners = make_runners(adapter, pool, goal, req, len(queue))
        for r in runners:
            for slot in range(min(r.pool.num_envs, len(queue))):
                r.start(slot, queue.pop())
        if len(runners) == 2:
            run_pipelined(*runners, on_end)
        else:
            run_sequential(runners[0], on_end)
    return [done[s] for s in req.seeds if s in done], [outcomes[s] for s in req.seeds]
