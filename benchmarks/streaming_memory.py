"""Issue 13, T6: a tuning epoch at the paper's trajectory count without the trajectories in memory.

The paper's GROOT iteration holds 400 rollouts x 200 steps (about 12 GB of 224x224 frames).
This benchmark writes --rollouts x --steps episodes of MineStudio's GrootPolicy (the tiny test
config, random weights, --frame pixels square) to a real RolloutSet on disk, then, each in a
fresh process, runs one tuning epoch (log-probs of every trajectory, forward + backward to the
goal, feature cache on) two ways:

  in memory  goalbank.logprobs.TrajectoryLogProbs over the loaded trajectories (what a tune did);
  streamed   goalbank.streaming.StreamedLogProbs, `logp_batch` trajectories at a time from disk;

and prints each one's peak resident memory above the process's state before the epoch
(ru_maxrss), against a limit set here (--limit-mib) that the in-memory form of the frames alone
exceeds. The two epochs' log-probs and gradients are compared too.

    python benchmarks/streaming_memory.py [--rollouts 400 --steps 200 --frame 32 --logp-batch 16 --limit-mib 160]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def write_rollouts(path: Path, n: int, steps: int, frame: int) -> int:
    from goalbank.protocol import Trajectory
    from goalbank.records import RolloutSet

    rs = RolloutSet(path)
    rs.open({"task": "streaming-benchmark"}, torch.zeros(64))
    rng = np.random.default_rng(0)
    frames = 0
    for i in range(n):
        rs.write(Trajectory(
            id=f"t{i}", obs={"image": rng.integers(0, 255, (steps, frame, frame, 3), dtype=np.uint8)},
            actions={"buttons": rng.integers(0, 8641, (steps, 1)), "camera": rng.integers(0, 121, (steps, 1))},
            rewards=np.zeros(steps, np.float32), success=False, seed=i, scenario="train", goal_ref="bench"))
        frames += steps
    return frames * frame * frame * 3


def child(args: argparse.Namespace) -> None:
    """One epoch in this process; prints JSON: peak RSS growth, log-probs and gradient."""
    sys.path.insert(0, str(ROOT))
    from goalbank.adapters.groot.adapter import GrootAdapter, build_policy

    from goalbank.logprobs import TrajectoryLogProbs
    from goalbank.records import RolloutSet
    from goalbank.streaming import StreamedLogProbs
    from tests.minecraft_support import TINY_GROOT

    torch.set_num_threads(1)
    torch.manual_seed(0)
    adapter = GrootAdapter(build_policy(dict(TINY_GROOT)), source="random weights", frame_size=args.frame, chunk=8)
    rollouts = RolloutSet(args.dir)
    seeds = list(range(args.rollouts))
    goal = torch.randn(64, generator=torch.Generator().manual_seed(1)).requires_grad_(True)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if args.mode == "memory":
        lp = TrajectoryLogProbs(adapter, rollouts.load(seeds), args.logp_batch, normalize=False)
    else:
        lp = StreamedLogProbs(adapter, rollouts, seeds, args.logp_batch, normalize=False,
                              cache_dir=Path(args.dir) / f"cache-{args.mode}", lengths=[args.steps] * args.rollouts)
    values = lp(goal)
    values.sum().backward()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"extra_mib": (peak - before) / 1024, "values": values.detach().tolist()[:8],
                      "grad": goal.grad.tolist()}))


def run_child(args: argparse.Namespace, mode: str, folder: Path) -> dict:
    cmd = [sys.executable, __file__, "--child", mode, "--dir", str(folder), "--rollouts", str(args.rollouts),
           "--steps", str(args.steps), "--frame", str(args.frame), "--logp-batch", str(args.logp_batch)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"{mode} epoch failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rollouts", type=int, default=400)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--frame", type=int, default=32)
    ap.add_argument("--logp-batch", type=int, default=16)
    ap.add_argument("--limit-mib", type=float, default=160.0)
    ap.add_argument("--child", choices=["memory", "streamed"])
    ap.add_argument("--dir")
    args = ap.parse_args()
    if args.child:
        args.mode = args.child
        return child(args)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "rollouts"
        frame_bytes = write_rollouts(folder, args.rollouts, args.steps, args.frame)
        print(f"{args.rollouts} rollouts x {args.steps} steps of {args.frame}x{args.frame} frames: "
              f"{frame_bytes / 2**20:.0f} MiB of frames in memory; limit set here {args.limit_mib:.0f} MiB")
        streamed = run_child(args, "streamed", folder)
        memory = run_child(args, "memory", folder)
    g_s, g_m = torch.tensor(streamed["grad"]), torch.tensor(memory["grad"])
    same = torch.allclose(torch.tensor(streamed["values"]), torch.tensor(memory["values"]), atol=1e-3) and \
        torch.allclose(g_s, g_m, atol=1e-3, rtol=1e-3)
    print(f"in memory: +{memory['extra_mib']:.0f} MiB peak over the process before the epoch")
    print(f"streamed (logp_batch {args.logp_batch}): +{streamed['extra_mib']:.0f} MiB peak "
          f"({'within' if streamed['extra_mib'] <= args.limit_mib else 'OVER'} the {args.limit_mib:.0f} MiB limit; "
          f"{memory['extra_mib'] / max(streamed['extra_mib'], 1e-9):.1f}x less than in memory)")
    print(f"log-probs and gradient of the two epochs agree: {same}")


if __name__ == "__main__":
    main()
