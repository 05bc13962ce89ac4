"""Sequence log-probs of a fixed trajectory set under any goal, in length buckets.

Trajectories are sorted by length and cut into chunks of `chunk`, so a chunk pads little; the
adapter's goal-independent features (its speed hook) are computed once per chunk here, so each
optimisation epoch pays only for the goal-dependent part of the network.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from goalbank.errors import GoalbankError
from goalbank.losses import sequence_logps
from goalbank.protocol import PolicyAdapter, Trajectory, TrajectoryBatch


class TrajectoryLogProbs:
    """`logps(goal)` -> (N,) summed (or length-normalised) log-probs of the recorded actions."""

    def __init__(
        self,
        adapter: PolicyAdapter,
        trajs: Sequence[Trajectory],
        chunk: int,
        normalize: bool,
        use_cache: bool = True,
    ) -> None:
        self.adapter = adapter
        self.normalize = normalize
        order = sorted(range(len(trajs)), key=lambda i: trajs[i].length)
        self.chunks: list[tuple[list[int], TrajectoryBatch, Any]] = []
        for s in range(0, len(order), chunk):
            idx = order[s : s + chunk]
            batch = TrajectoryBatch.from_trajectories([trajs[i] for i in idx], device=adapter.placement.device)
            with torch.no_grad():
                feats = adapter.goal_independent_features(batch) if use_cache else None
            self.chunks.append((idx, batch, feats))
        self.n = len(trajs)
        self.lengths = torch.tensor([t.length for t in trajs], dtype=torch.float64)

    def __call__(self, goal: torch.Tensor, adapter: PolicyAdapter | None = None) -> torch.Tensor:
        """Log-probs under `goal`, with this set's adapter or another one of the same family
        (the frozen reference copy of a policy whose weights are being trained)."""
        adapter = adapter or self.adapter
        out: list[torch.Tensor] = [torch.zeros(())] * self.n
        for idx, batch, feats in self.chunks:
            step = adapter.log_probs(batch, goal, feats).float()  # sums in float32 whatever the compute dtype
            if step.shape != batch.mask.shape:
                raise GoalbankError(
                    f"adapter {adapter.name} returned log-probs of shape {tuple(step.shape)}, "
                    f"expected {tuple(batch.mask.shape)}"
                )
            seq = sequence_logps(step, batch.mask.to(step.device), self.normalize).cpu()  # the loss is on the CPU
            for j, i in enumerate(idx):
                out[i] = seq[j]
        return torch.stack(out)


__all__ = ["TrajectoryLogProbs"]
