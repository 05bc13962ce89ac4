"""Why the flow-matching surrogate shares its (t, eps) draws between goal and reference.

On a tiny random-weight SmolVLA (adapters/smolvla/tiny.py) and real PushT rollouts, measure the
per-trajectory difference  logp(goal) - logp(g_ref)  for a small goal change, under R draw
seeds: with shared draws (goal and reference scored on the same (t, eps), what PGT uses) and
with independent draws. The DPO margin is built from exactly this difference, so its Monte
Carlo noise decides whether PGT can learn anything. Prints both noise levels and their ratio.

    python benchmarks/vla_surrogate.py [--trajectories 8] [--steps 16] [--repeats 8]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
from pathlib import Path

import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main() -> None:
    from goalbank.adapters.smolvla.adapter import load_adapter
    from goalbank.adapters.smolvla.tiny import TinySmolVLAConfig, write_tiny_smolvla

    from goalbank.envs import env_factory
    from goalbank.pools import SerialEnvPool
    from goalbank.protocol import TrajectoryBatch
    from goalbank.rollout import collect
    from goalbank.tasks import load_task

    ap = argparse.ArgumentParser()
    ap.add_argument("--trajectories", type=int, default=8)
    ap.add_argument("--steps", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--perturb", type=float, default=0.01)
    args = ap.parse_args()

    root = Path(tempfile.mkdtemp())
    ckpt = write_tiny_smolvla(root / "smolvla", TinySmolVLAConfig())
    spec = dataclasses.replace(load_task("pusht"), max_steps=args.steps)
    adapter = load_adapter(spec, checkpoint=str(ckpt))
    g_ref = adapter.initial_goal(spec.prompt)
    pool = SerialEnvPool(env_factory(spec, "train", adapter), min(4, args.trajectories))
    try:
        trajs, _ = collect(
            adapter, pool, g_ref, list(range(args.trajectories)), max_steps=args.steps,
            scenario="bench", goal_ref="prompt", salt="bench",
        )
    finally:
        pool.close()
    batch = TrajectoryBatch.from_trajectories(trajs)
    gen = torch.Generator().manual_seed(0)
    goal = g_ref + args.perturb * torch.randn(g_ref.shape, generator=gen)

    def total(a, g) -> torch.Tensor:
        with torch.no_grad():
            return (a.log_probs(batch, g, a.goal_independent_features(batch)) * batch.mask).sum(dim=1)

    # common random numbers: the same draws for goal and reference (seed r), versus the
    # reference scored with unrelated draws (seed 1000 + r); std across r is the estimator noise
    shared, indep = [], []
    for r in range(args.repeats):
        a = load_adapter(spec, checkpoint=str(ckpt), surrogate_seed=r)
        b = load_adapter(spec, checkpoint=str(ckpt), surrogate_seed=1000 + r)
        on_goal = total(a, goal)
        shared.append(on_goal - total(a, g_ref))
        indep.append(on_goal - total(b, g_ref))
    shared_t, indep_t = torch.stack(shared), torch.stack(indep)  # (repeats, trajectories)
    s_shared = float(shared_t.std(dim=0).mean())
    s_indep = float(indep_t.std(dim=0).mean())
    print(f"{args.trajectories} PushT trajectories x {args.steps} steps, {args.repeats} draw seeds, "
          f"goal change {args.perturb} per entry")
    print(f"logp(goal) - logp(ref) per trajectory: mean {float(shared_t.mean()):+.4f}")
    print(f"  noise (std across draw seeds), shared draws:      {s_shared:.4f}")
    print(f"  noise (std across draw seeds), independent draws: {s_indep:.4f}")
    print(f"  ratio independent / shared: {s_indep / max(s_shared, 1e-12):.0f}x")


if __name__ == "__main__":
    main()
