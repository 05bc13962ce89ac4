"""Issue 13, T1: rollouts against the simulator's own rate, idle and under contention.

In one process, on the shipped BabyAI policy and `pickup_blue_box`'s training envs:

  raw      64 minigrid envs stepped with random actions (no policy): the simulator's rate;
  collect  `goalbank.rollout.collect` with the policy at workers = 0 and its automatic thread
           policy and pipelining, on the same number of env slots;
  before   the same collection as it ran before (one loop over the pool, torch's own threads);

each measured idle and again while a CPU-bound process runs beside it (`--load`: one busy
process per core but one, started by this script). Then the process pool: steps/s with 1 and
2 worker processes on one pool kept open (the steady state a tune now runs in), and the time
to start a 2-worker pool (what a tune used to pay per evaluation).

Prints each ratio next to its target (collect / raw >= 0.8 idle and under load; 2 workers / 1
worker >= 1.7).

    python benchmarks/rollout_rate.py [--episodes 256] [--envs 64]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from collections.abc import Iterator
from contextlib import contextmanager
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
    import goalbank.rollout as rollout
    from goalbank.threads import ThreadChooser

    saved = rollout.pipelines, ThreadChooser.for_rollouts
    rollout.pipelines = lambda *a: False
    ThreadChooser.for_rollouts = classmethod(lambda cls, workers: cls(candidates=(torch.get_num_threads(),)))
    try:
        yield
    finally:
        rollout.pipelines, ThreadChooser.for_rollouts = saved


def measure(spec: Any, adapter: Any, goal: torch.Tensor, args: argparse.Namespace) -> tuple[float, float, float]:
    """(raw env rate, collect now, collect as before) in steps/s."""
    collect_rate(spec, adapter, goal, args.envs, args.envs)  # warm-up
    c = collect_rate(spec, adapter, goal, args.envs, args.episodes)
    with as_before():
        b = collect_rate(spec, adapter, goal, args.envs, args.episodes)
    r = raw_rate(spec, adapter, args.envs, args.episodes * spec.max_steps // 2)
    return r, c, b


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

    raw, col, old = measure(spec, adapter, goal, args)
    print(f"idle:   raw {raw:7.0f} steps/s  collect {col:7.0f} steps/s  collect/raw = {col / raw:.2f} (target >= 0.8); "
          f"before: {old:.0f} steps/s = {old / raw:.2f}")

    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    neighbours = [ctx.Process(target=burn, args=(stop,), daemon=True) for _ in range(max(1, cores - 1))]
    for p in neighbours:
        p.start()
    try:
        time.sleep(1.0)
        raw_l, col_l, old_l = measure(spec, adapter, goal, args)
    finally:
        stop.set()
        for p in neighbours:
            p.join(timeout=5)
    print(f"loaded: raw {raw_l:7.0f} steps/s  collect {col_l:7.0f} steps/s  collect/raw = {col_l / raw_l:.2f} "
          f"(target >= 0.8; {len(neighbours)} CPU-bound neighbour(s)); before: {old_l:.0f} steps/s = {old_l / raw_l:.2f}")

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
