"""Issue 13, T1: rollouts against the simulator's own rate, idle and under contention.

In one process, on the shipped BabyAI policy and `pickup_blue_box`'s training envs:

  raw      64 minigrid envs stepped with random actions (no policy): the simulator's rate;
  replay   the same pool replaying the actions `collect` chose, seed for seed: the simulator's
           rate on exactly the episodes `collect` ran (resets included);
  collect  `goalbank.rollout.collect` with the policy at workers = 0 and its automatic thread
           policy and pipelining, on the same number of env slots;
  before   the same collection as it ran before issue 13 (one loop over the pool, torch's own
           threads, every view through the conv encoder: no rollout session);

each measured idle and again while a CPU-bound process runs beside it (`--load`: one busy
process per core but one, started by this script). Then the process pool: steps/s with 1 and
2 worker processes on one pool kept open (the steady state a tune now runs in), and the time
to start a 2-worker pool (what a tune used to pay per evaluation).

Prints each ratio next to its target (collect / raw >= 0.8 idle and under load; 2 workers / 1
worker >= 1.7), and the policy's measured share of a collect, which bounds both: see
`policy_share`.

    python benchmarks/rollout_rate.py [--episodes 256] [--envs 64]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from typing import Any

import numpy as np
import torch

from goalbank.envs import env_factory
from goalbank.pools import make_pool
from goalbank.registry import get_family
from goalbank.rollout import collect
from goalbank.tasks import load_task
from goalbank.threads import usable_cores


def burn(stop: Any) -> None:
    """A CPU-bound neighbour: what a shared machine or another job does to our cores."""
    x = 0
    while not stop.is_set():
        for _ in range(10_000):
            x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def raw_rate(spec: Any, adapter: Any, envs: int, steps: int) -> float:
    pool = make_pool(env_factory(spec, "train", adapter), envs)
    rng = np.random.default_rng(0)
    try:
        for i in range(envs):
            pool.reset(i, i)
        t0, done = time.perf_counter(), 0
        while done < steps:
            res = pool.step([int(a) for a in rng.integers(0, 7, envs)])
            for i in range(envs):
                if res.terminated[i] or res.truncated[i]:
                    pool.reset(i, done + i)
            done += envs
        return done / (time.perf_counter() - t0)
    finally:
        pool.close()


def replay_rate(spec: Any, adapter: Any, goal: torch.Tensor, envs: int, episodes: int) -> tuple[float, float]:
    """(collect's steps/s, the pool's steps/s replaying collect's actions on the same seeds and
    slot schedule): the second is the simulator alone on identical work."""
    pool = make_pool(env_factory(spec, "train", adapter), envs)
    seeds = list(range(episodes))
    try:
        t0 = time.perf_counter()
        trajs, outcomes = collect(adapter, pool, goal, seeds, max_steps=spec.max_steps, scenario="train",
                                  goal_ref="bench", salt="bench", record=True, keep_frames=True)
        col = sum(o.length for o in outcomes) / (time.perf_counter() - t0)
        actions = {t.seed: [int(a) for a in t.actions["action"]] for t in trajs}
        queue, slot_seed, pos = list(reversed(seeds)), [None] * envs, [0] * envs
        t0, steps = time.perf_counter(), 0
        for i in range(min(envs, len(queue))):
            slot_seed[i] = queue.pop()
            pool.reset(i, slot_seed[i])
        while any(s is not None for s in slot_seed):
            pool.step([actions[s][pos[i]] if s is not None else None for i, s in enumerate(slot_seed)])
            for i, s in enumerate(slot_seed):
                if s is None:
                    continue
                pos[i] += 1
                steps += 1
                if pos[i] == len(actions[s]):
                    slot_seed[i] = queue.pop() if queue else None
                    if slot_seed[i] is not None:
                        pos[i] = 0
                        pool.reset(i, slot_seed[i])
        return col, steps / (time.perf_counter() - t0)
    finally:
        pool.close()


def collect_rate(spec: Any, adapter: Any, goal: torch.Tensor, envs: int, episodes: int, workers: int = 0,
                 pool: Any = None) -> float:
    own = pool is None
    pool = pool or make_pool(env_factory(spec, "train", adapter), envs, workers)
    try:
        t0 = time.perf_counter()
        _, outcomes = collect(adapter, pool, goal, list(range(episodes)), max_steps=spec.max_steps,
                              scenario="train", goal_ref="bench", salt="bench", record=False)
        return sum(o.length for o in outcomes) / (time.perf_counter() - t0)
    finally:
        if own:
            pool.close()


@contextmanager
def as_before() -> Iterator[None]:
    """Collection as it was before issue 13: one loop over the whole pool, torch's own threads."""
    from goalbank.adapters.babyai.adapter import BabyAIAdapter

    import goalbank.rollout as rollout
    from goalbank.threads import ThreadChooser

    saved = rollout.pipelines, ThreadChooser.for_rollouts, BabyAIAdapter.rollout_session
    rollout.pipelines = lambda *a: False
    ThreadChooser.for_rollouts = classmethod(lambda cls, workers: cls(candidates=(torch.get_num_threads(),)))
    BabyAIAdapter.rollout_session = lambda self, goal: nullcontext()
    try:
        yield
    finally:
        rollout.pipelines, ThreadChooser.for_rollouts, BabyAIAdapter.rollout_session = saved


def policy_share(spec: Any, adapter: Any, goal: torch.Tensor, envs: int, episodes: int) -> float:
    """The policy's share of a workers = 0 collect: time inside `SlotRunner.decide` over the whole
    collect. It bounds both T1 targets: in one process collect/raw cannot pass about 1 - share,
    and a synchronous pool (the main process acts while the workers wait, then the reverse)
    scales from 1 to 2 workers by at most 1 / (share + (1 - share) / 2) (Amdahl)."""
    from goalbank.rollout import SlotRunner

    spent = [0.0]
    decide = SlotRunner.decide

    def timed(self: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return decide(self)
        finally:
            spent[0] += time.perf_counter() - t0

    SlotRunner.decide = timed  # type: ignore[method-assign]
    try:
        pool = make_pool(env_factory(spec, "train", adapter), envs)
        try:
            t0 = time.perf_counter()
            collect(adapter, pool, goal, list(range(episodes)), max_steps=spec.max_steps, scenario="train",
                    goal_ref="bench", salt="bench", record=False)
            total = time.perf_counter() - t0
        finally:
            pool.close()
    finally:
        SlotRunner.decide = decide  # type: ignore[method-assign]
    return spent[0] / total


def measure(spec: Any, adapter: Any, goal: torch.Tensor, args: argparse.Namespace) -> dict[str, float]:
    """Steps/s: raw (random actions), collect now, its replay, collect as before."""
    collect_rate(spec, adapter, goal, args.envs, args.envs)  # warm-up
    rates = {"collect": collect_rate(spec, adapter, goal, args.envs, args.episodes)}
    _, rates["replay"] = replay_rate(spec, adapter, goal, args.envs, args.episodes)
    with as_before():
        rates["before"] = collect_rate(spec, adapter, goal, args.envs, args.episodes)
    rates["raw"] = raw_rate(spec, adapter, args.envs, args.episodes * spec.max_steps // 2)
    return rates


def report(label: str, r: dict[str, float], note: str = "") -> None:
    print(f"{label}: raw {r['raw']:7.0f} steps/s  replay {r['replay']:7.0f}  collect {r['collect']:7.0f}  "
          f"collect/raw = {r['collect'] / r['raw']:.2f}, collect/replay = {r['collect'] / r['replay']:.2f} "
          f"(target >= 0.8{note}); before: {r['before']:.0f} steps/s = {r['before'] / r['raw']:.2f} of raw")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument("--envs", type=int, default=64)
    args = ap.parse_args()
    spec = load_task("pickup_blue_box")
    adapter = get_family("babyai").build_adapter(spec, {})
    goal = adapter.initial_goal(spec.prompt)
    cores = usable_cores()
    print(f"{cores} usable cores, torch {torch.get_num_threads()} thread(s) before collection")

    report("idle  ", measure(spec, adapter, goal, args))
    share = policy_share(spec, adapter, goal, args.envs, args.episodes)
    print(f"policy share of a workers = 0 collect: {share:.2f} (time in SlotRunner.decide); so collect/raw <= "
          f"~{1 - share:.2f} in one process, and 2 workers / 1 <= {1 / (share + (1 - share) / 2):.2f} with a "
          f"synchronous pool (Amdahl); 1.7x needs a share <= {2 / 1.7 - 1:.3f}")

    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    neighbours = [ctx.Process(target=burn, args=(stop,), daemon=True) for _ in range(max(1, cores - 1))]
    for p in neighbours:
        p.start()
    try:
        time.sleep(1.0)
        loaded = measure(spec, adapter, goal, args)
    finally:
        stop.set()
        for p in neighbours:
            p.join(timeout=5)
    report("loaded", loaded, f"; {len(neighbours)} CPU-bound neighbour(s)")

    t0 = time.perf_counter()
    pool2 = make_pool(env_factory(spec, "train", adapter), args.envs, 2)
    pool2.reset(0, 0)
    start2 = time.perf_counter() - t0
    pool1 = make_pool(env_factory(spec, "train", adapter), args.envs, 1)
    try:
        rates = {}
        for name, pool in (("1 worker", pool1), ("2 workers", pool2)):
            collect_rate(spec, adapter, goal, args.envs, args.envs, pool=pool)  # warm-up
            rates[name] = collect_rate(spec, adapter, goal, args.envs, args.episodes, pool=pool)
    finally:
        pool1.close()
        pool2.close()
    print(f"process pool (kept open): 1 worker {rates['1 worker']:.0f} steps/s, 2 workers {rates['2 workers']:.0f}"
          f" steps/s: 2/1 = {rates['2 workers'] / rates['1 worker']:.2f} (target >= 1.7); "
          f"starting a 2-worker pool took {start2:.1f} s")


if __name__ == "__main__":
    main()
