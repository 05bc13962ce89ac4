"""Collecting episodes: vectorised environments, batched policy inference, paired seeds.

Every episode is defined by its seed alone: the environment is reset with it, and its actions
are sampled from an RNG seeded from it (plus a salt naming the purpose, e.g. "eval"). Which
other episodes share a batch therefore never changes an episode, so two goals evaluated on
the same seeds are compared on exactly paired draws.

The worker layer is `EnvPool` (goalbank.protocol): `SerialEnvPool` steps environments in this
process, `ProcessEnvPool` in worker processes. A Ray pool would implement the same methods.
"""

from __future__ import annotations

import contextlib
import hashlib
import multiprocessing as mp
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from goalbank.errors import GoalbankError
from goalbank.protocol import PolicyAdapter, StepResult, Trajectory
from goalbank.records import RolloutSet

EnvFactory = Callable[[], Any]


# ----------------------------------------------------------------------------- pools


class SerialEnvPool:
    """Environments stepped one after another in this process (cheap envs, tests)."""

    def __init__(self, make_env: EnvFactory, num_envs: int) -> None:
        self.envs = [make_env() for _ in range(num_envs)]

    @property
    def num_envs(self) -> int:
        return len(self.envs)

    def reset(self, slot: int, seed: int) -> Any:
        obs, _ = self.envs[slot].reset(seed=seed)
        return obs

    def step(self, actions: Sequence[Any | None]) -> StepResult:
        return _step_all(self.envs, actions)

    def close(self) -> None:
        for e in self.envs:
            close = getattr(e, "close", None)
            if close:
                close()


def _step_all(envs: Sequence[Any], actions: Sequence[Any | None]) -> StepResult:
    n = len(envs)
    obs: list[Any] = [None] * n
    rewards = np.zeros(n, dtype=np.float32)
    term = np.zeros(n, dtype=bool)
    trunc = np.zeros(n, dtype=bool)
    infos: list[dict[str, Any]] = [{} for _ in range(n)]
    for i, (env, a) in enumerate(zip(envs, actions, strict=True)):
        if a is None:
            continue
        o, r, te, tr, info = env.step(a)
        obs[i], rewards[i], term[i], trunc[i], infos[i] = o, float(r), bool(te), bool(tr), dict(info)
    return StepResult(obs=obs, rewards=rewards, terminated=term, truncated=trunc, infos=infos)


def merge_steps(parts: Sequence[tuple[Any, ...]]) -> StepResult:
    """One StepResult from the (obs, rewards, terminated, truncated, infos) of each worker, in
    slot order."""
    return StepResult(
        obs=[o for p in parts for o in p[0]],
        rewards=np.concatenate([p[1] for p in parts]),
        terminated=np.concatenate([p[2] for p in parts]),
        truncated=np.concatenate([p[3] for p in parts]),
        infos=[i for p in parts for i in p[4]],
    )


def _worker(conn: Any, make_env: EnvFactory, n: int) -> None:
    envs = [make_env() for _ in range(n)]
    try:
        while True:
            cmd, arg = conn.recv()
            if cmd == "reset":
                slot, seed = arg
                conn.send(envs[slot].reset(seed=seed)[0])
            elif cmd == "step":
                r = _step_all(envs, arg)
                conn.send((r.obs, r.rewards, r.terminated, r.truncated, r.infos))
            elif cmd == "close":
                break
    finally:
        for e in envs:
            getattr(e, "close", lambda: None)()
        conn.close()


class ProcessEnvPool:
    """Environments spread over worker processes (`make_env` must be picklable)."""

    def __init__(
        self, make_env: EnvFactory, num_envs: int, workers: int, start_method: str = "forkserver"
    ) -> None:
        ctx = mp.get_context(start_method)
        workers = max(1, min(workers, num_envs))
        sizes = [num_envs // workers + (1 if i < num_envs % workers else 0) for i in range(workers)]
        self._slots: list[tuple[int, int]] = [(w, j) for w, k in enumerate(sizes) for j in range(k)]
        self._sizes = sizes
        self._conns, self._procs = [], []
        for k in sizes:
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(child, make_env, k), daemon=True)
            p.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(p)

    @property
    def num_envs(self) -> int:
        return len(self._slots)

    def reset(self, slot: int, seed: int) -> Any:
        w, j = self._slots[slot]
        self._conns[w].send(("reset", (j, seed)))
        return self._conns[w].recv()

    def step(self, actions: Sequence[Any | None]) -> StepResult:
        start = 0
        for w, k in enumerate(self._sizes):
            self._conns[w].send(("step", list(actions[start : start + k])))
            start += k
        return merge_steps([c.recv() for c in self._conns])

    def close(self) -> None:
        for c in self._conns:
            with contextlib.suppress(BrokenPipeError, OSError):
                c.send(("close", None))
        for p in self._procs:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()


POOLS = ("process", "ray")


def make_pool(make_env: EnvFactory, num_envs: int, workers: int = 0, backend: str | None = None) -> Any:
    """workers=0: in-process; otherwise that many workers: processes, or Ray actors with
    backend "ray" (default: $GOALBANK_POOL, else "process"; `--pool` on the CLI)."""
    import os

    backend = backend or os.environ.get("GOALBANK_POOL") or "process"
    if backend not in POOLS:
        raise GoalbankError(f"unknown worker pool {backend!r}", hint=f"use one of {', '.join(POOLS)}")
    if workers <= 0:
        return SerialEnvPool(make_env, num_envs)
    if backend == "ray":
        from goalbank.rollout_ray import RayEnvPool

        return RayEnvPool(make_env, num_envs, workers)
    return ProcessEnvPool(make_env, num_envs, workers)


# ----------------------------------------------------------------------------- collection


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
class _Running:
    seed: int
    obs: list[dict[str, np.ndarray]] = field(default_factory=list)
    actions: list[dict[str, np.ndarray]] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    success: bool = False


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
) -> tuple[list[Trajectory], list[Outcome]]:
    """Run one episode per seed with `goal`, batching inference over the pool's slots.

    With `out`, episodes already recorded there are loaded instead of re-run (resume), and
    each new episode is written as soon as it ends. `progress(k)` is called as k episodes end.
    """
    seeds = list(seeds)
    if len(set(seeds)) != len(seeds):
        raise GoalbankError("duplicate seeds in a collection", hint="each episode is identified by its seed")
    done: dict[int, Trajectory] = {}
    if out is not None:
        have = out.done_seeds() & set(seeds)
        for t in out.load(sorted(have)):
            done[t.seed] = t
        if progress and done:
            progress(len(done))
    todo = [s for s in seeds if s not in done]
    outcomes: dict[int, Outcome] = {s: Outcome(s, t.success, t.ret, t.length) for s, t in done.items()}
    goal = goal.detach()
    n = pool.num_envs
    state = adapter.initial_state(n)
    running: list[_Running | None] = [None] * n
    gens: list[torch.Generator | None] = [None] * n
    obs_now: list[dict[str, np.ndarray] | None] = [None] * n
    queue = list(reversed(todo))

    def start(slot: int) -> None:
        nonlocal state
        seed = queue.pop()
        running[slot] = _Running(seed)
        gens[slot] = action_generator(seed, salt)
        obs_now[slot] = adapter.preprocess(pool.reset(slot, seed))
        state = adapter.reset_state(state, slot)

    for slot in range(min(n, len(queue))):
        start(slot)
    dummy = next((o for o in obs_now if o is not None), None)
    with torch.no_grad():
        while any(r is not None for r in running):
            batch = {k: np.stack([(o if o is not None else dummy)[k] for o in obs_now]) for k in dummy}
            g_list = None if deterministic else [g if g is not None else torch.Generator() for g in gens]
            out_act = adapter.act(batch, state, goal, g_list)
            state = out_act.state
            env_actions = [
                adapter.env_action(out_act.actions, i) if running[i] is not None else None for i in range(n)
            ]
            res = pool.step(env_actions)
            for i, r in enumerate(running):
                if r is None:
                    continue
                if record:
                    r.obs.append(obs_now[i])
                    r.actions.append({k: v[i] for k, v in out_act.actions.items()})
                r.rewards.append(float(res.rewards[i]))
                r.success = r.success or bool(res.infos[i].get("success", res.rewards[i] > 0))
                ended = res.terminated[i] or res.truncated[i] or len(r.rewards) >= max_steps
                if not ended:
                    obs_now[i] = adapter.preprocess(res.obs[i])
                    continue
                rewards = np.asarray(r.rewards, dtype=np.float32)
                outcomes[r.seed] = Outcome(r.seed, r.success, float(rewards.sum()), len(rewards))
                if record:
                    traj = Trajectory(
                        id=f"{scenario}-{r.seed}",
                        obs={k: np.stack([o[k] for o in r.obs]) for k in r.obs[0]},
                        actions={k: np.stack([a[k] for a in r.actions]) for k in r.actions[0]},
                        rewards=rewards,
                        success=r.success,
                        seed=r.seed,
                        scenario=scenario,
                        goal_ref=goal_ref,
                    )
                    done[r.seed] = traj
                    if out is not None:
                        out.write(traj)
                running[i], gens[i], obs_now[i] = None, None, None
                if progress:
                    progress(1)
                if queue:
                    start(i)
    return [done[s] for s in seeds if s in done], [outcomes[s] for s in seeds]
