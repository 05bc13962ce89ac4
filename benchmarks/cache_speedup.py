"""What the goal-independent feature cache buys on the shipped adapters.

For each policy, on one padded batch of trajectories, it times (median of --repeat runs):

  (a) one tuning epoch without the cache: `adapter.log_probs(batch, goal, None)`, summed over the
      real (unpadded) steps, forward + backward to the goal;
  (b) the same epoch with the cache: `feats = adapter.goal_independent_features(batch)` once, then
      `adapter.log_probs(batch, goal, feats)` every epoch;
  (c) the goal-dependent sub-network alone on the cached features, called module by module
      without the adapter (its own forward + backward): the floor a cached epoch can reach.

and reports speed-up = a / b, overhead = b / c (what the adapter adds on top of that floor) and
the goal-dependent share of an uncached epoch, c / a.

Policies:
  * babyai: the shipped embedded-default policy with its shipped weights, on trajectories it
    records itself on `pickup_blue_box` (training seeds and options) from its prompt's goal. The
    goal enters right after embedding + first conv, so only those are cached; FiLM, conv2, fc,
    GRU and head are goal-dependent.
  * groot: MineStudio's GrootPolicy with the tutorial config (ViT-B/32-CLIP backbone, hiddim
    1024; random weights, nothing downloaded) on random 224x224 frames (compute does not depend
    on pixel values). Backbone + 1x1 up-projection are cached; fuser, decoder and action head are
    goal-dependent.
  * late fusion: a synthetic conv encoder -> GRU -> (+ goal) -> head policy. An UPPER BOUND, NOT
    A SHIPPED DESIGN: a BabyAI policy built this way learned to ignore its goal, and no shipped
    adapter fuses the goal this late.

    python benchmarks/cache_speedup.py [--threads 1] [--babyai-trajectories 64]
        [--groot-trajectories 4 --groot-frames 16] [--late-trajectories 32 --late-steps 16]
        [--skip groot] [--out [PATH]]   # --out alone writes benchmarks/results/cache_speedup.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from goalbank.protocol import Trajectory, TrajectoryBatch

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "cache_speedup.json"
from minecraft_cache import TUTORIAL  # noqa: E402 (benchmarks/ is on sys.path when run as a script)

Loss = Callable[[torch.Tensor], torch.Tensor]


def fwd_bwd(loss: Loss, goal0: torch.Tensor, repeat: int) -> float:
    """Median seconds of `loss(goal).backward()` from a fresh leaf goal (one warm-up run first)."""
    times = []
    for i in range(repeat + 1):
        goal = goal0.detach().clone().requires_grad_(True)
        t0 = time.perf_counter()
        loss(goal).backward()
        dt = time.perf_counter() - t0
        assert goal.grad is not None and torch.isfinite(goal.grad).all()
        if i:  # the first run pays for allocator warm-up
            times.append(dt)
    return statistics.median(times)


def once(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def masked_sum(logp: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (logp * mask).sum()


def measure(
    name: str,
    batch: TrajectoryBatch,
    goal: torch.Tensor,
    log_probs: Callable[[TrajectoryBatch, torch.Tensor, Any], torch.Tensor],
    features: Callable[[TrajectoryBatch], Any],
    goal_dependent: Callable[[Any, torch.Tensor], torch.Tensor],
    repeat: int,
    **extra: Any,
) -> dict[str, Any]:
    """(a), (b), (c) for one policy; checks that all three compute the same log-probs."""
    mask = batch.mask.float()
    feats, t_cache = once(lambda: features(batch))
    with torch.no_grad():
        ref = masked_sum(log_probs(batch, goal, None), mask)
        for other in (log_probs(batch, goal, feats), goal_dependent(feats, goal)):
            err = abs(float(masked_sum(other, mask) - ref))
            assert err <= 1e-4 * max(1.0, abs(float(ref))), f"{name}: log-probs differ by {err}"
    a = fwd_bwd(lambda g: masked_sum(log_probs(batch, g, None), mask), goal, repeat)
    b = fwd_bwd(lambda g: masked_sum(log_probs(batch, g, feats), mask), goal, repeat)
    c = fwd_bwd(lambda g: masked_sum(goal_dependent(feats, g), mask), goal, repeat)
    n, t = batch.mask.shape
    real = int(batch.mask.sum())
    cache_bytes = sum(x.numel() * x.element_size() for x in (feats if isinstance(feats, tuple) else (feats,)))
    return {
        "policy": name,
        "trajectories": n,
        "padded_frames": n * t,
        "real_frames": real,
        "real_share": real / (n * t),
        "cache_build_s": t_cache,
        "cache_mib": cache_bytes / 2**20,
        "epoch_no_cache_s": a,
        "epoch_cache_s": b,
        "goal_dependent_s": c,
        "speedup": a / b,
        "overhead": b / c,
        "goal_dependent_share": c / a,
        "ms_per_real_frame_cache": 1e3 * b / real,
        **extra,
    }


# ----------------------------------------------------------------------------- babyai (shipped)


def collect_babyai(adapter: Any, n: int, seed0: int) -> tuple[list[Trajectory], torch.Tensor, str]:
    """`n` episodes of the shipped policy from its prompt's goal, one env at a time, each sampled
    with its own seeded RNG (a minimal copy of goalbank's collector)."""
    from goalbank.adapters.babyai.env import env_factory

    from goalbank.tasks import load_task

    spec = load_task("pickup_blue_box")
    goal = adapter.initial_goal(spec.prompt)
    make = env_factory(spec, {**spec.env, **spec.train.options})
    env = make()
    trajs = []
    with torch.no_grad():
        for seed in range(seed0, seed0 + n):
            raw, _ = env.reset(seed=seed)
            gen = [torch.Generator().manual_seed(seed)]
            state = adapter.initial_state(1)
            obs_t: dict[str, list[np.ndarray]] = {}
            acts, rewards, success = [], [], False
            for _ in range(spec.max_steps):
                obs = adapter.preprocess(raw)
                for k, v in obs.items():
                    obs_t.setdefault(k, []).append(v)
                out = adapter.act({k: v[None] for k, v in obs.items()}, state, goal, gen)
                state = out.state
                acts.append(out.actions["action"][0])
                raw, r, term, trunc, _ = env.step(adapter.env_action(out.actions, 0))
                rewards.append(r)
                if term or trunc:
                    success = bool(term and r > 0)
                    break
            trajs.append(
                Trajectory(
                    id=f"babyai-{seed}",
                    obs={k: np.stack(v) for k, v in obs_t.items()},
                    actions={"action": np.asarray(acts, np.int64)},
                    rewards=np.asarray(rewards, np.float32),
                    success=success,
                    seed=seed,
                    scenario="train",
                    goal_ref="prompt",
                )
            )
    env.close()
    return trajs, goal, spec.name


def bench_babyai(n: int, repeat: int) -> dict[str, Any]:
    from goalbank.adapters.babyai.adapter import load_adapter

    adapter = load_adapter(None)
    trajs, goal, task = collect_babyai(adapter, n, seed0=0)
    batch = TrajectoryBatch.from_trajectories(trajs)
    policy = adapter.policy
    actions = batch.actions["action"].long().unsqueeze(-1)

    with torch.no_grad():  # the encoder's output at every padded step: the reference path's input
        spatial, d = policy.encode(batch.obs["image"], batch.obs["direction"])

    def goal_dependent(_feats: Any, g: torch.Tensor) -> torch.Tensor:
        # the goal-dependent modules on every padded step: fuse (FiLM, conv2, fc), GRU, head (the
        # shipped log_probs runs the per-frame ones once per distinct real frame instead)
        logits = policy.head(policy.gru(policy.fuse(spatial, d, g))[0], g)
        return torch.log_softmax(logits, -1).gather(-1, actions).squeeze(-1)

    return measure(
        "babyai (shipped)",
        batch,
        goal,
        adapter.log_probs,
        adapter.goal_independent_features,
        goal_dependent,
        repeat,
        task=task,
        successes=sum(t.success for t in trajs),
        parameters=sum(p.numel() for p in policy.parameters()),
        cached="embeddings + conv1",
        goal_dependent_modules="FiLM1, conv2 + FiLM2, fc, GRU, head",
    )


# ----------------------------------------------------------------------------- groot (tutorial)


def bench_groot(n: int, frames: int, repeat: int) -> dict[str, Any]:
    from einops import rearrange
    from goalbank.adapters.groot.adapter import GrootAdapter, build_policy
    from goalbank.adapters.minecraft.policy import ACTION_KEYS, renormalise

    torch.manual_seed(0)
    policy = build_policy(dict(TUTORIAL))
    adapter = GrootAdapter(policy, source="random", frame_size=224)
    g = torch.Generator().manual_seed(0)
    batch = TrajectoryBatch(
        {"image": torch.randint(0, 255, (n, frames, 224, 224, 3), dtype=torch.uint8, generator=g)},
        {
            "buttons": torch.randint(0, 8641, (n, frames, 1), generator=g),
            "camera": torch.randint(0, 121, (n, frames, 1), generator=g),
        },
        torch.ones(n, frames, dtype=torch.bool),
        [str(i) for i in range(n)],
    )
    hid, chunk = adapter.hiddim, adapter.chunk

    def goal_dependent(feats: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """What GrootPolicy.forward runs after the backbone: z token + fuser, decoder, pi head
        (chunk by chunk with the decoder's memory carried, as the adapter does)."""
        dec = policy.decoder
        had, old = hasattr(dec, "first"), getattr(dec, "first", None)
        memory = policy.initial_state(n)
        out = []
        try:
            for s in range(0, frames, chunk):
                f = feats[:, s : s + chunk].float()
                b, t = f.shape[:2]
                dec.first = torch.zeros((b, t), dtype=torch.bool)
                x = rearrange(f, "b t c h w -> (b t) (h w) c")
                x = policy.fuser(torch.cat([x, z.view(1, 1, hid).expand(b * t, 1, hid)], dim=1))
                x, memory = dec(rearrange(x.mean(dim=1), "(b t) c -> b t c", b=b), memory)
                acts = {k: batch.actions[k][:, s : s + t].long().reshape(b, -1, 1) for k in ACTION_KEYS}
                out.append(policy.pi_head.logprob(acts, renormalise(policy.pi_head(x))))
        finally:
            if had:
                dec.first = old
            else:
                del dec.first
        return torch.cat(out, dim=1)

    return measure(
        "groot (tutorial cfg)",
        batch,
        torch.randn(hid, generator=g),
        adapter.log_probs,
        adapter.goal_independent_features,
        goal_dependent,
        repeat,
        parameters=sum(p.numel() for p in policy.parameters()),
        cached="ViT-B/32-CLIP backbone + updim",
        goal_dependent_modules="fuser (2 layers, 50 tokens), decoder (4 layers), pi head",
        frames_note="random 224x224 frames, no padding",
    )


# ----------------------------------------------------------------------------- late fusion (bound)


class LateGoalPolicy(nn.Module):
    """conv encoder -> GRU -> + goal -> head. Upper bound only: not a shipped design."""

    def __init__(self, width: int, goal_dim: int = 512, actions: int = 12) -> None:
        super().__init__()
        c = width
        self.encoder = nn.Sequential(
            nn.Conv2d(3, c, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(c, 2 * c, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(2 * c, 4 * c, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(4 * c, 4 * c, 3, padding=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(1),
            nn.Flatten(),
            nn.Linear(4 * c, 256),
            nn.ReLU(),
        )
        self.gru = nn.GRU(256, 256, batch_first=True)
        self.goal = nn.Linear(goal_dim, 256)
        self.head = nn.Sequential(nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, actions))
        for p in self.parameters():
            p.requires_grad_(False)

    def features(self, batch: TrajectoryBatch) -> torch.Tensor:
        img = batch.obs["image"]
        n, t = img.shape[:2]
        x = img.float().div(255).reshape(n * t, *img.shape[2:]).permute(0, 3, 1, 2)
        return self.gru(self.encoder(x).reshape(n, t, -1))[0]

    def after_cache(self, h: torch.Tensor, goal: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        logits = self.head(torch.relu(h + self.goal(goal)))
        return torch.log_softmax(logits, -1).gather(-1, actions).squeeze(-1)


def bench_late(n: int, steps: int, image: int, width: int, repeat: int) -> dict[str, Any]:
    torch.manual_seed(0)
    net = LateGoalPolicy(width)
    g = torch.Generator().manual_seed(0)
    batch = TrajectoryBatch(
        {"image": torch.randint(0, 255, (n, steps, image, image, 3), dtype=torch.uint8, generator=g)},
        {"a": torch.randint(0, 12, (n, steps), generator=g)},
        torch.ones(n, steps, dtype=torch.bool),
        [str(i) for i in range(n)],
    )
    actions = batch.actions["a"].long().unsqueeze(-1)

    def log_probs(b: TrajectoryBatch, goal: torch.Tensor, feats: Any) -> torch.Tensor:
        return net.after_cache(feats if feats is not None else net.features(b), goal, actions)

    return measure(
        "late fusion (UPPER BOUND, not shipped)",
        batch,
        torch.zeros(512),
        log_probs,
        net.features,
        lambda feats, goal: net.after_cache(feats, goal, actions),
        repeat,
        parameters=sum(p.numel() for p in net.parameters()),
        cached="conv encoder + GRU",
        goal_dependent_modules="goal linear + 2-layer head",
        frames_note=f"random {image}x{image} frames, no padding",
    )


# ----------------------------------------------------------------------------- report


def print_table(rows: list[dict[str, Any]]) -> None:
    head = (
        f"{'policy':<40} {'traj':>4} {'frames real/padded':>19} {'(a) no cache':>12} {'(b) cache':>10} "
        f"{'(c) goal-dep':>12} {'a/b speed-up':>12} {'b/c overhead':>12} {'c/a':>6}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        frames = f"{r['real_frames']}/{r['padded_frames']} ({100 * r['real_share']:.0f}%)"
        print(
            f"{r['policy']:<40} {r['trajectories']:>4} {frames:>19} {r['epoch_no_cache_s']:>11.3f}s "
            f"{r['epoch_cache_s']:>9.3f}s {r['goal_dependent_s']:>11.3f}s {r['speedup']:>11.2f}x "
            f"{r['overhead']:>11.2f}x {100 * r['goal_dependent_share']:>5.0f}%"
        )
    print()
    for r in rows:
        print(
            f"{r['policy']}: cached {r['cached']} once in {r['cache_build_s']:.3f} s ({r['cache_mib']:.1f} MiB); "
            f"per epoch the goal-dependent {r['goal_dependent_modules']} remain; "
            f"{r['ms_per_real_frame_cache']:.3f} ms per real frame with the cache"
        )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per measurement (median)")
    ap.add_argument("--babyai-trajectories", type=int, default=64)
    ap.add_argument("--groot-trajectories", type=int, default=4)
    ap.add_argument("--groot-frames", type=int, default=16)
    ap.add_argument("--late-trajectories", type=int, default=32)
    ap.add_argument("--late-steps", type=int, default=16)
    ap.add_argument("--late-image", type=int, default=96)
    ap.add_argument("--late-width", type=int, default=64)
    ap.add_argument("--skip", action="append", default=[], choices=["babyai", "groot", "late"])
    ap.add_argument(
        "--out", nargs="?", const=str(DEFAULT_OUT), default=None, help=f"write JSON (default {DEFAULT_OUT})"
    )
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows, errors = [], {}
    t_start = time.perf_counter()
    if "babyai" not in args.skip:
        rows.append(bench_babyai(args.babyai_trajectories, args.repeat))
    if "groot" not in args.skip:
        try:
            rows.append(bench_groot(args.groot_trajectories, args.groot_frames, args.repeat))
        except ImportError as e:  # MineStudio (goalbank[minecraft]) missing
            errors["groot"] = f"{type(e).__name__}: {e}"
            print(f"groot skipped: {errors['groot']}")
    if "late" not in args.skip:
        rows.append(
            bench_late(args.late_trajectories, args.late_steps, args.late_image, args.late_width, args.repeat)
        )
    print(
        f"\none tuning epoch = forward + backward of the summed real-step log-probs w.r.t. the goal; "
        f"median of {args.repeat}; {torch.get_num_threads()} thread(s); {platform.processor() or platform.machine()}\n"
    )
    print_table(rows)
    total = time.perf_counter() - t_start
    print(f"\ntotal {total:.0f} s")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "threads": torch.get_num_threads(),
            "repeat": args.repeat,
            "torch": torch.__version__,
            "machine": platform.machine(),
            "results": rows,
            "errors": errors,
            "late_fusion_is_upper_bound_not_shipped": True,
        }
        out.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
