"""Issue 17: the runtime's per-step cost over calling the shipped adapter directly (target <= 5%).

Both paths do the same work a deployment loop must do: preprocess each slot's raw observation,
stack them, `act` under no-grad with one RNG per slot, convert the actions to the environment's
format. `GoalAgent.act` adds the goal lookup per slot and the episode bookkeeping. Timed on the
BabyAI policy (the embedded default) with real minigrid observations, at 1 and 64 slots, the
two paths interleaved in blocks so that drift in the machine's speed hits both alike.

    python benchmarks/runtime_overhead.py [--steps 400] [--blocks 10]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalbank.bank.store import GoalBank
from goalbank.envs import env_factory
from goalbank.pools import SerialEnvPool
from goalbank.registry import get_family
from goalbank.runtime import GoalAgent
from goalbank.tasks import load_task


def measure(adapter: Any, bank: GoalBank, spec: Any, goal: torch.Tensor, slots: int, steps: int,
            blocks: int) -> tuple[float, float]:
    """Median seconds per step: (the adapter called directly, GoalAgent.act)."""
    pool = SerialEnvPool(env_factory(spec, "id", adapter), slots)
    raw = [pool.reset(i, 1_000_000 + i) for i in range(slots)]
    pool.close()
    agent = GoalAgent(adapter, bank, num_envs=slots)
    agent.set_task(spec.name)
    for i in range(slots):
        agent.begin_episode(i, seed=i)
    state = [adapter.initial_state(slots)]
    gens = [torch.Generator().manual_seed(i) for i in range(slots)]

    def direct() -> None:
        pre = [adapter.preprocess(o) for o in raw]
        batch = {k: np.stack([p[k] for p in pre]) for k in pre[0]}
        with torch.no_grad():
            out = adapter.act(batch, state[0], goal, gens)
        state[0] = out.state
        [adapter.env_action(out.actions, i) for i in range(slots)]

    def through_agent() -> None:
        agent.act(raw)

    for f in (direct, through_agent):  # warm-up
        for _ in range(20):
            f()
    times: dict[str, list[float]] = {"direct": [], "agent": []}
    for _ in range(blocks):
        for name, f in (("direct", direct), ("agent", through_agent)):
            t0 = time.perf_counter()
            for _ in range(steps):
                f()
            times[name].append((time.perf_counter() - t0) / steps)
    return statistics.median(times["direct"]), statistics.median(times["agent"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=400, help="steps per block")
    ap.add_argument("--blocks", type=int, default=10)
    args = ap.parse_args()
    spec = load_task("pickup_blue_box")
    adapter = get_family("babyai").build_adapter(spec, {})
    goal = adapter.initial_goal(spec.prompt)
    with tempfile.TemporaryDirectory() as tmp:
        bank = GoalBank(Path(tmp) / "bank")
        bank.put(spec.name, goal, prompt=spec.prompt, adapter=adapter.name, policy_fingerprint=adapter.fingerprint,
                 method="prompt", config={"task_spec": spec.to_dict()})
        for slots in (1, 64):
            d, a = measure(adapter, bank, spec, goal, slots, args.steps, args.blocks)
            print(f"{slots:3d} slot(s): adapter directly {d * 1e3:.3f} ms/step, GoalAgent.act {a * 1e3:.3f} ms/step: "
                  f"overhead {100 * (a / d - 1):+.1f}% (target <= 5%; median of {args.blocks} blocks of "
                  f"{args.steps} steps)")


if __name__ == "__main__":
    main()
