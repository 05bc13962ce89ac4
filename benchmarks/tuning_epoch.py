"""Issue 13, T2: a tuning epoch against the irreducible work over the real, unpadded frames.

On rollouts the shipped BabyAI policy records itself from a poor prompt (`pickup_yellow_key`,
"fetch the golden key": most episodes fail and run to max_steps, a few end early, so lengths
vary as much as they do in a real tune), it times (median of --repeat, forward + backward to the
goal, the feature cache on, as the engine runs it):

  (a) one epoch as the engine runs it: `TrajectoryLogProbs(...)(goal).sum().backward()`, i.e.
      length-bucketed chunks and the adapter's `log_probs` (packed: the goal-dependent layers on
      the real frames only, the GRU on a packed sequence);
  (b) the same epoch through the padded path the adapter used before (goal-dependent layers on
      every padded frame, the GRU over the padded batch), for the before/after;
  (c) the floor: the goal-dependent layers called module by module on the R real frames already
      gathered into one flat batch, the GRU on one packed sequence of every trajectory, no
      chunking, no scatter: the work no implementation can skip.

It prints a / c (target <= 1.1) and b / c.

    python benchmarks/tuning_epoch.py [--rollouts 400] [--repeat 7] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch import nn

from goalbank.envs import env_factory
from goalbank.logprobs import TrajectoryLogProbs
from goalbank.pools import make_pool
from goalbank.protocol import TrajectoryBatch
from goalbank.registry import get_family
from goalbank.rollout import collect
from goalbank.tasks import load_task

TARGET = 1.1


def median_seconds(run: Callable[[torch.Tensor], torch.Tensor], goal0: torch.Tensor, repeat: int) -> float:
    times = []
    for i in range(repeat + 1):
        goal = goal0.detach().clone().requires_grad_(True)
        t0 = time.perf_counter()
        run(goal).backward()
        if i:  # the first run warms up
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def padded_features(policy: nn.Module, chunks: list) -> list[tuple[TrajectoryBatch, torch.Tensor, torch.Tensor]]:
    """Each chunk's encoder output at every padded step (what the padded path consumed)."""
    with torch.no_grad():
        return [(batch, *policy.encode(batch.obs["image"], batch.obs["direction"])) for _, batch, _ in chunks]


def padded_epoch(policy: nn.Module, chunks: list, goal: torch.Tensor) -> torch.Tensor:
    total = goal.new_zeros(())
    for batch, spatial, d in chunks:
        logits = policy.sequence_logits(spatial, d, goal)
        logp = torch.log_softmax(logits, -1).gather(-1, batch.actions["action"].long().unsqueeze(-1)).squeeze(-1)
        total = total + (logp * batch.mask).sum()
    return total


def floor_inputs(chunks: list) -> tuple[torch.Tensor, ...]:
    """Every real frame of every chunk, flat, plus what packs them into one sequence batch (the
    shipped features hold each distinct frame once: `index` maps the real frames back to them)."""
    spatial, d, actions, lengths = [], [], [], []
    for _, batch, (s, dd, index) in chunks:
        m = batch.mask
        spatial.append(s[index])
        d.append(dd[index])
        actions.append(batch.actions["action"][m].long())
        lengths.append(m.sum(1))
    return torch.cat(spatial), torch.cat(d), torch.cat(actions), torch.cat(lengths)


def floor_epoch(policy: nn.Module, flat: tuple, goal: torch.Tensor, packed_gru: bool = False) -> torch.Tensor:
    spatial, d, actions, lengths = flat
    x = policy.fuse(spatial, d, goal)  # (R, H): the real frames only
    seqs = list(torch.split(x, lengths.tolist()))
    if packed_gru:
        h = torch.cat(nn.utils.rnn.unpack_sequence(policy.gru(nn.utils.rnn.pack_sequence(seqs, enforce_sorted=False))[0]))
    else:  # the GRU over a zero-padded batch, outputs read back at the real steps
        padded = nn.utils.rnn.pad_sequence(seqs, batch_first=True)
        mask = torch.arange(padded.shape[1]).unsqueeze(0) < lengths.unsqueeze(1)
        h = policy.gru(padded)[0][mask]
    logp = torch.log_softmax(policy.head(h, goal), -1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    return logp.sum()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rollouts", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    spec = load_task("pickup_yellow_key")
    adapter = get_family("babyai").build_adapter(spec, {})
    goal = adapter.initial_goal(spec.prompt)
    pool = make_pool(env_factory(spec, "train", adapter), 64)
    try:
        trajs, _ = collect(adapter, pool, goal, spec.split("train").seeds.seeds(args.rollouts), max_steps=spec.max_steps,
                           scenario="train", goal_ref="prompt", salt="bench")
    finally:
        pool.close()
    lp = TrajectoryLogProbs(adapter, trajs, chunk=256, normalize=False, use_cache=True)
    frames = sum(t.length for t in trajs)
    padded = sum(b.mask.numel() for _, b, _ in lp.chunks)
    flat = floor_inputs(lp.chunks)
    # the floor and the shipped path compute the same number (up to float rounding)
    same = torch.allclose(lp(goal).sum(), floor_epoch(adapter.policy, flat, goal), rtol=1e-4)
    a = median_seconds(lambda g: lp(g).sum(), goal, args.repeat)
    padded_chunks = padded_features(adapter.policy, lp.chunks)
    b = median_seconds(lambda g: padded_epoch(adapter.policy, padded_chunks, g), goal, args.repeat)
    # the floor is the cheaper of a packed and a padded GRU over the flat real frames
    c = min(median_seconds(lambda g, packed=packed: floor_epoch(adapter.policy, flat, g, packed), goal, args.repeat)
            for packed in (False, True))
    print(f"{len(trajs)} rollouts of pickup_yellow_key from its prompt: {frames} real frames, "
          f"{padded} in padded chunks ({frames / padded:.0%} real); {torch.get_num_threads()} thread(s)")
    print(f"shipped epoch (packed) {a * 1e3:.1f} ms | padded path {b * 1e3:.1f} ms | floor {c * 1e3:.1f} ms"
          f" | shipped and floor agree: {same}")
    distinct = sum(f[0].shape[0] for _, _, f in lp.chunks)
    print(f"distinct frames (per chunk): {distinct} of {frames} real ({frames / distinct:.2f}x fewer through the "
          "goal-dependent per-frame layers; the floor counts every real frame)")
    print(f"T2 shipped / floor = {a / c:.2f} (target <= {TARGET}); before (padded) / floor = {b / c:.2f}")


if __name__ == "__main__":
    main()
