"""Run one episode with a stored goal: the shortest path from a bank to a policy acting.

The goal's metadata records its whole task spec and the adapter options it was tuned with, so
nothing has to be re-typed: `run_episode("pickup_yellow_key@prod")` rebuilds the policy, checks
the goal against it (adapter, fingerprint, shape, and signatures with `trusted_keys`), builds the
task's environment for the split and plays one episode. Episode `index` of a split is the very
episode `goalbank eval` scored at that position (same seed, same action-sampling salt; on the
same device and dtype, since sampled actions depend on the logits' last bits).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from goalbank.bank.signing import TrustedKeys
from goalbank.bank.store import GoalBank
from goalbank.errors import GoalbankError
from goalbank.protocol import PolicyAdapter, Trajectory


@dataclass
class Episode:
    """One finished episode and where it came from."""

    ref: str  # the exact version, e.g. pickup_yellow_key:v3
    split: str
    seed: int
    success: bool
    ret: float
    length: int
    trajectory: Trajectory  # observations (as the policy saw them), actions, rewards


def load_policy(ref: str, bank: GoalBank | str | os.PathLike[str] | None = None,
                adapter_options: dict[str, Any] | None = None, *, allow_mismatch: bool = False) -> PolicyAdapter:
    """The policy `ref`'s goal was tuned for, rebuilt from the options recorded with it (plus
    `adapter_options`, e.g. `{"device": "cuda"}`). Raises if its environment cannot run here, or
    if the rebuilt policy is not the one the goal was tuned for (other weights in the options)
    unless `allow_mismatch`."""
    gb = bank if isinstance(bank, GoalBank) else GoalBank(bank)
    return policy_of(gb.get(ref), adapter_options, allow_mismatch)


def policy_of(record: Any, adapter_options: dict[str, Any] | None, allow_mismatch: bool) -> PolicyAdapter:
    """`load_policy` for a record already read (so a caller holding one reads the bank once)."""
    from goalbank.evaluate import checked_adapter, recorded_spec

    return checked_adapter(record, recorded_spec(record.meta), adapter_options or {}, {}, allow_mismatch)


def run_episode(
    ref: str,
    bank: GoalBank | str | os.PathLike[str] | None = None,
    *,
    split: str = "id",
    index: int = 0,
    policy: PolicyAdapter | None = None,
    adapter_options: dict[str, Any] | None = None,
    allow_mismatch: bool = False,
    trusted_keys: Iterable[str | os.PathLike[str]] | TrustedKeys | None = None,
) -> Episode:
    """Play episode `index` of `split` (a held-out split, or "train") with `ref`'s goal.

    `policy` reuses an adapter you already built (it is checked against the goal like any
    other); without it the recorded policy is rebuilt (`load_policy`)."""
    from goalbank.deploy import load
    from goalbank.envs import env_factory
    from goalbank.evaluate import EVAL_SALT, recorded_spec
    from goalbank.pools import make_pool
    from goalbank.rollout import collect

    gb = bank if isinstance(bank, GoalBank) else GoalBank(bank)
    record = gb.get(ref)
    spec = recorded_spec(record.meta)
    if split not in ("train", *spec.eval):
        raise GoalbankError(f"task {spec.name!r} has no split {split!r}",
                            hint=f"choose one of: {', '.join(['train', *spec.eval])}")
    seeds = spec.split(split).seeds
    if not 0 <= index < seeds.count:
        raise GoalbankError(f"episode index {index} is outside split {split!r} ({seeds.count} seeds)",
                            hint=f"use an index from 0 to {seeds.count - 1}")
    adapter = policy or policy_of(record, adapter_options, allow_mismatch)
    goal, _ = load(record.ref, gb, adapter, allow_mismatch=allow_mismatch, trusted_keys=trusted_keys)
    seed = seeds.seeds(index + 1)[index]
    pool = make_pool(env_factory(spec, split, adapter), 1)
    try:
        (traj,), (outcome,) = collect(adapter, pool, goal.to(adapter.goal_dtype), [seed], max_steps=spec.max_steps,
                                      scenario=split, goal_ref=record.ref, salt=EVAL_SALT)
    finally:
        pool.close()
    return Episode(record.ref, split, seed, outcome.success, outcome.ret, outcome.length, traj)


__all__ = ["Episode", "load_policy", "run_episode"]
