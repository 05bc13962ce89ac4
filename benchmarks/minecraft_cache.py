"""GROOT's speed hook: the image backbone over every frame, cached once per rollout set.

Builds MineStudio's GrootPolicy with the tutorial config (ViT-B/32-CLIP backbone, hiddim 1024;
random weights, nothing downloaded) and times one tuning epoch (log-probs of N trajectories of
T frames at 224x224, plus the backward pass to the goal) with and without the features from
`goal_independent_features`. Also prints the cache's size.

    python benchmarks/minecraft_cache.py [--trajectories 4] [--frames 16] [--small]
"""

from __future__ import annotations

import argparse
import time

import torch

TUTORIAL = {  # minestudio/tutorials/offline/3_pretrain_groots/groot_config.yaml
    "backbone": "vit_base_patch32_clip_224.openai",
    "hiddim": 1024,
    "freeze_backbone": True,
    "video_encoder_kwargs": {
        "num_spatial_layers": 2,
        "num_temporal_layers": 4,
        "num_heads": 8,
        "dropout": 0.1,
    },
    "image_encoder_kwargs": {"num_layers": 2, "num_heads": 8, "dropout": 0.1},
    "decoder_kwargs": {"num_layers": 4, "timesteps": 128, "mem_len": 128},
}


def main() -> None:
    from goalbank.adapters.groot.adapter import GrootAdapter, build_policy

    from goalbank.protocol import TrajectoryBatch

    ap = argparse.ArgumentParser()
    ap.add_argument("--trajectories", type=int, default=4)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(torch.get_num_threads())
    policy = build_policy(dict(TUTORIAL))
    n_params = sum(p.numel() for p in policy.parameters())
    adapter = GrootAdapter(policy, source="random", frame_size=224)
    n, t = args.trajectories, args.frames
    g = torch.Generator().manual_seed(0)
    batch = TrajectoryBatch(
        {"image": torch.randint(0, 255, (n, t, 224, 224, 3), dtype=torch.uint8, generator=g)},
        {
            "buttons": torch.randint(0, 8641, (n, t, 1), generator=g),
            "camera": torch.randint(0, 121, (n, t, 1), generator=g),
        },
        torch.ones(n, t, dtype=torch.bool),
        [str(i) for i in range(n)],
    )

    def epoch(features) -> float:
        goal = torch.randn(1024, requires_grad=True)
        t0 = time.perf_counter()
        adapter.log_probs(batch, goal, features).sum().backward()
        return time.perf_counter() - t0

    t0 = time.perf_counter()
    feats = adapter.goal_independent_features(batch)
    t_cache = time.perf_counter() - t0
    plain = min(epoch(None) for _ in range(args.repeats))
    cached = min(epoch(feats) for _ in range(args.repeats))
    adapter.feature_dtype = torch.bfloat16
    half = adapter.goal_independent_features(batch)
    cached_half = min(epoch(half) for _ in range(args.repeats))
    goal = torch.randn(1024)
    with torch.no_grad():
        err = float(
            (adapter.log_probs(batch, goal, half) - adapter.log_probs(batch, goal, feats)).abs().max()
        )
    print(
        f"GrootPolicy (tutorial config, random weights): {n_params / 1e6:.0f}M parameters, {torch.get_num_threads()} threads"
    )
    print(f"{n} trajectories x {t} frames at 224x224")
    print(f"building the cache once: {t_cache:.2f} s; {feats.numel() * feats.element_size() / 2**20:.1f} MiB")
    print(f"epoch without cache: {plain:.2f} s; with cache: {cached:.2f} s; speed-up {plain / cached:.1f}x")
    print(
        f"bfloat16 cache (-O feature_dtype=bfloat16): {half.numel() * half.element_size() / 2**20:.1f} MiB, "
        f"epoch {cached_half:.2f} s, max |log-prob error| {err:.3g} nats per step"
    )
    per_frame = feats[0, 0].numel() * feats.element_size()
    print(
        f"cache per frame {per_frame / 1024:.0f} KiB: 400 rollouts x 200 steps = {400 * 200 * per_frame / 2**30:.1f} GiB"
    )


if __name__ == "__main__":
    main()
