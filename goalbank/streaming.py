"""Sequence log-probs read from the rollout records on disk, one chunk at a time.

At the paper's Minecraft scale an iteration holds 400 rollouts of 200 frames, about 12 GB of
frames plus GROOT's feature cache: more than a laptop's memory. `StreamedLogProbs` keeps
only each trajectory's seed and length. A forward pass loads `chunk` trajectories from the
RolloutSet (its lossless records), computes their log-probs without a graph and drops them;
the backward pass streams them again and back-propagates chunk by chunk, weighted by the
loss's gradient with respect to each log-prob (a chunk-level checkpoint: one extra forward
without a graph buys memory bounded by one chunk). The goal-independent features are
computed once and kept on disk next to the records, memory-mapped when read.

Peak memory is thus set by `logp_batch` (the chunk size), not by the number of rollouts;
benchmarks/streaming_memory.py measures it. Only the goal is trained this way (PGT): a
baseline that trains the policy's weights keeps the in-memory path.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch

from goalbank.errors import GoalbankError
from goalbank.fileio import atomic_write_bytes, stable_digest
from goalbank.losses import sequence_logps
from goalbank.protocol import PolicyAdapter, TrajectoryBatch
from goalbank.records import RolloutSet


class StreamedLogProbs:
    """`logps(goal)` -> (N,) log-probs of the recorded actions of `seeds` in `rollouts`,
    differentiable with respect to `goal`, holding at most one chunk in memory."""

    def __init__(self, adapter: PolicyAdapter, rollouts: RolloutSet, seeds: Sequence[int], chunk: int,
                 normalize: bool, use_cache: bool = True, cache_dir: Path | None = None,
                 lengths: Sequence[int] | None = None) -> None:
        self.adapter, self.rollouts, self.normalize = adapter, rollouts, normalize
        self.seeds = list(seeds)
        self.n = len(self.seeds)
        if lengths is None:  # read one episode at a time
            lengths = [int(t.length) for s in self.seeds for t in rollouts.load([s])]
        lengths = [int(n) for n in lengths]
        self.lengths = torch.tensor(lengths, dtype=torch.float64)
        order = sorted(range(self.n), key=lambda i: lengths[i])
        self.chunks = [order[s : s + chunk] for s in range(0, self.n, chunk)]
        self.cache_dir = (cache_dir or rollouts.root / "feature-cache") if use_cache else None
        # the policy, and the layout of its features (a cache from an older layout is not read)
        fmt = adapter.features_format
        self.key = adapter.fingerprint.removeprefix("sha256:")[:16] + (f"-{fmt}" if fmt else "")

    def batch(self, idx: list[int]) -> TrajectoryBatch:
        trajs = self.rollouts.load([self.seeds[i] for i in idx])
        return TrajectoryBatch.from_trajectories(trajs, device=self.adapter.placement.device)

    def features(self, k: int, batch: TrajectoryBatch, adapter: PolicyAdapter) -> Any:
        """Chunk k's goal-independent features: computed once, then read back (memory-mapped)."""
        if self.cache_dir is None:
            return None
        seeds = ",".join(str(self.seeds[i]) for i in self.chunks[k])
        path = self.cache_dir / f"{self.key}-{stable_digest(seeds, 16)}.pt"  # the policy and the chunk's episodes
        if path.is_file():
            return torch.load(path, mmap=True, weights_only=True, map_location=adapter.placement.device)
        with torch.no_grad():
            feats = adapter.goal_independent_features(batch)
        if feats is not None:
            import io

            buf = io.BytesIO()
            torch.save(_to_cpu(feats), buf)
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(path, buf.getvalue())
        return feats

    def chunk_logps(self, goal: torch.Tensor, adapter: PolicyAdapter | None = None) -> Iterator[tuple[list[int], torch.Tensor]]:
        """(indices, sequence log-probs) per chunk, each chunk loaded and released in turn."""
        adapter = adapter or self.adapter
        for k, idx in enumerate(self.chunks):
            batch = self.batch(idx)
            step = adapter.log_probs(batch, goal, self.features(k, batch, adapter)).float()
            if step.shape != batch.mask.shape:
                raise GoalbankError(f"adapter {adapter.name} returned log-probs of shape {tuple(step.shape)}, "
                                    f"expected {tuple(batch.mask.shape)}")
            yield idx, sequence_logps(step, batch.mask.to(step.device), self.normalize).cpu()
            del batch, step

    def __call__(self, goal: torch.Tensor, adapter: PolicyAdapter | None = None) -> torch.Tensor:
        return _Streamed.apply(goal, self, adapter)


class _Streamed(torch.autograd.Function):
    """Forward without a graph; backward recomputes each chunk with one and accumulates."""

    @staticmethod
    def forward(ctx: Any, goal: torch.Tensor, lp: StreamedLogProbs, adapter: PolicyAdapter | None) -> torch.Tensor:
        ctx.lp, ctx.adapter = lp, adapter
        ctx.save_for_backward(goal)
        out = torch.zeros(lp.n, dtype=torch.float32)
        with torch.no_grad():
            for idx, seq in lp.chunk_logps(goal.detach(), adapter):
                out[idx] = seq
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor | None, None, None]:
        (goal,) = ctx.saved_tensors
        g = goal.detach().requires_grad_(True)
        with torch.enable_grad():
            for idx, seq in ctx.lp.chunk_logps(g, ctx.adapter):
                weights = grad_out[idx].to(seq.device)
                if bool(weights.abs().sum() > 0):  # pairs' trajectories only: unpaired ones cost a forward
                    (seq * weights).sum().backward()
        return (g.grad if g.grad is not None else torch.zeros_like(goal)), None, None


def _to_cpu(x: Any) -> Any:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().contiguous()
    if isinstance(x, dict):
        return {k: _to_cpu(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return type(x)(_to_cpu(v) for v in x)
    return x


__all__ = ["StreamedLogProbs"]
