"""Algorithm 1's stages, written once: collect -> pair -> optimise -> select and gate -> store.

Every tuning path (reward-ranked PGT, people-ranked rounds, continual runs, the full
fine-tuning baseline) calls these functions. They differ only in what they are given:

* `collect_stage` rolls out a behaviour (an adapter and a goal) on fresh training seeds;
* `pair_stage` asks a pair source: `RankedPairs` (reward or success) or `LabelledPairs` (people);
* `optimise_stage` trains a `Trainable`: the goal (PGT) or all weights (a baseline);
* `select_and_gate` keeps a checkpoint (held-out loss or validation rollouts) and refuses one
  significantly worse than the reference on validation seeds;
* `store_stage` puts a goal in the bank, recording the adapter's identity itself.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from goalbank.config import TuneConfig
from goalbank.envs import env_factory
from goalbank.evaluate import SplitResult, evaluate_goal
from goalbank.optimize import OptimizeResult, optimize
from goalbank.pairs import Pairs, load_labelled_pairs, select_success, select_top_bottom
from goalbank.pools import make_pool
from goalbank.progress import bar
from goalbank.protocol import PolicyAdapter, Trajectory
from goalbank.records import RolloutSet, goal_sha256
from goalbank.rollout import collect
from goalbank.stats import paired_diff_ci, paired_test
from goalbank.tasks import TaskSpec
from goalbank.trainables import Trainable


@dataclass
class TuningContext:
    """What every stage needs to know about the run it belongs to."""

    spec: TaskSpec
    adapter: PolicyAdapter
    cfg: TuneConfig
    progress: Any = None
    log: Callable[[str], None] = print


# ----------------------------------------------------------------------------- collect


@dataclass
class Collected:
    trajectories: list[Trajectory]
    seeds: list[int]
    goal_label: str
    rollouts: RolloutSet | None = None


def goal_label(task: str, version: int | None, goal: torch.Tensor) -> str:
    """How rollouts name the goal they were collected with."""
    return f"{task}:v{version}" if version is not None else f"prompt ({goal_sha256(goal)[:12]})"


def iteration_seeds(ctx: TuningContext, iteration: int) -> list[int]:
    """Fresh training seeds for each iteration: iteration i takes the i-th block of N."""
    n = ctx.cfg.rollouts
    return ctx.spec.rollout_seeds.seeds(n, offset=(iteration - 1) * n)


def open_rollout_set(ctx: TuningContext, root: Path, goal: torch.Tensor, label: str, salt: str) -> RolloutSet:
    """A resumable record of this collection, refusing to mix goals, policies or salts."""
    rollouts = RolloutSet(root)
    rollouts.open(
        {
            "task": ctx.spec.name,
            "split": "train",
            "adapter": ctx.adapter.name,
            "policy_fingerprint": ctx.adapter.fingerprint,
            "adapter_config": ctx.adapter.config(),  # e.g. STEVE-1's guidance scale
            "adapter_options": dict(ctx.adapter.build_options),
            "goal_ref": label,
            "max_steps": ctx.spec.max_steps,
            "sample_salt": salt,
        },
        goal,
    )
    return rollouts


def collect_stage(
    ctx: TuningContext,
    goal: torch.Tensor,
    seeds: list[int],
    *,
    label: str,
    salt: str,
    out: RolloutSet | None = None,
    adapter: PolicyAdapter | None = None,
) -> Collected:
    """Roll out `goal` (with `adapter`, default the run's) on training `seeds`, recording episodes."""
    adapter = adapter or ctx.adapter
    cfg = ctx.cfg
    pool = make_pool(env_factory(ctx.spec, "train", adapter), min(cfg.envs, len(seeds)), cfg.workers, cfg.pool)
    try:
        with bar(ctx.progress, f"rollouts ({label})", len(seeds)) as advance:
            trajs, _ = collect(
                adapter, pool, goal, seeds, max_steps=ctx.spec.max_steps, scenario="train",
                goal_ref=label, salt=salt, out=out, progress=advance,
            )
    finally:
        pool.close()
    return Collected(trajs, list(seeds), label, out)


# ----------------------------------------------------------------------------- pair


class PairSource(Protocol):
    """Turns a collection into preference pairs (indices into its trajectories)."""

    def pairs(self, trajectories: list[Trajectory], seed: int) -> Pairs: ...


@dataclass(frozen=True)
class RankedPairs:
    """Pairs from the reward: winners among successes (`success`) or best vs worst return."""

    mode: str
    count: int

    def pairs(self, trajectories: list[Trajectory], seed: int) -> Pairs:
        if self.mode == "success":
            return select_success([t.success for t in trajectories], self.count, seed=seed)
        return select_top_bottom([t.ret for t in trajectories], self.count, seed=seed)


@dataclass(frozen=True)
class LabelledPairs:
    """Pairs people chose, from a JSONL/CSV file of trajectory ids."""

    path: Path

    def pairs(self, trajectories: list[Trajectory], seed: int) -> Pairs:
        return load_labelled_pairs(self.path, [t.id for t in trajectories])


def pair_stage(source: PairSource, collected: Collected, seed: int) -> Pairs:
    return source.pairs(collected.trajectories, seed)


# ----------------------------------------------------------------------------- optimise


def optimise_stage(
    ctx: TuningContext, trainable: Trainable, collected: Collected, pairs: Pairs, label: str = "goal"
) -> OptimizeResult:
    return optimize(trainable, ctx.adapter, collected.trajectories, pairs, ctx.cfg,
                    progress=ctx.progress, label=label)


# ----------------------------------------------------------------------------- select and gate


@dataclass
class ValidationScores:
    """Per-episode validation results, computed once per distinct snapshot."""

    ctx: TuningContext
    cache: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return min(self.ctx.cfg.val_episodes, self.ctx.spec.validation.seeds.count)

    def values(self, trainable: Trainable, snapshot: Any, label: str) -> np.ndarray:
        key = trainable.key(snapshot)
        if key not in self.cache:
            c = self.ctx
            with trainable.acting(snapshot) as (adapter, goal):
                self.cache[key] = evaluate_goal(
                    adapter, c.spec, goal, "val", self.episodes, envs=c.cfg.envs, workers=c.cfg.workers,
                    pool=c.cfg.pool, progress=c.progress, label=label,
                ).values
        return self.cache[key]


@dataclass
class Verdict:
    """What select-and-gate decided for one optimisation."""

    outcome: str  # "accepted" | "unchanged" | "rejected"
    candidate: Any  # the kept snapshot (the reference itself unless accepted)
    selection: dict[str, Any] | None = None
    gate: dict[str, Any] | None = None
    message: str | None = None

    @property
    def accepted(self) -> bool:
        return self.outcome == "accepted"


def select_on_validation(
    trainable: Trainable, opt: OptimizeResult, val: ValidationScores
) -> dict[str, Any] | None:
    """Pick the checkpoint (the reference, epoch 0, included) with the best validation score."""
    if val.episodes <= 0 or not opt.checkpoints:
        return None
    scores = {
        e: float(val.values(trainable, s, f"epoch {e}").mean()) for e, s in sorted(opt.checkpoints.items())
    }
    best = max(scores, key=lambda e: (scores[e], -e))  # ties: the earliest (closest to the reference)
    return {"epoch": best, "scores": {str(e): v for e, v in scores.items()}}


def validation_gate(trainable: Trainable, candidate: Any, val: ValidationScores) -> dict[str, Any] | None:
    """Paired comparison of candidate and reference on validation seeds; refuses a significant drop."""
    if val.episodes <= 0:
        return None
    ref = val.values(trainable, trainable.reference(), "reference")
    new = val.values(trainable, candidate, "candidate")
    diff = paired_diff_ci(new, ref)
    return {
        "episodes": val.episodes,
        "reference": float(ref.mean()),
        "candidate": float(new.mean()),
        "diff": diff.to_dict(),
        "p": paired_test(new, ref),
        "rejected": bool(diff.hi < 0),
    }


def select_and_gate(
    ctx: TuningContext, trainable: Trainable, opt: OptimizeResult, val: ValidationScores, iteration: int
) -> Verdict:
    """Keep the held-out-best or the validation-best checkpoint, then gate it against the reference."""
    candidate, selection = opt.best, None
    if ctx.cfg.checkpoint_select == "validation":
        selection = select_on_validation(trainable, opt, val)
        if selection is not None:
            candidate = opt.checkpoints[selection["epoch"]]
    reference = trainable.reference()
    if trainable.key(candidate) == trainable.key(reference):
        where = "on validation seeds" if selection else "on held-out pairs"
        return Verdict("unchanged", reference, selection, None,
                       f"iteration {iteration}: no optimised checkpoint beat the reference {where}; unchanged")
    gate = validation_gate(trainable, candidate, val)
    if gate and gate["rejected"]:
        d = gate["diff"]
        msg = (
            f"iteration {iteration} rejected: on {gate['episodes']} validation seeds the new checkpoint "
            f"scored {gate['candidate']:.3f} vs {gate['reference']:.3f} (diff {d['mean']:+.3f} "
            f"[{d['lo']:+.3f}, {d['hi']:+.3f}]); keeping the reference"
        )
        return Verdict("rejected", reference, selection, gate, msg)
    return Verdict("accepted", candidate, selection, gate)


# ----------------------------------------------------------------------------- evaluate and store


def evaluate_stage(
    ctx: TuningContext, goal: torch.Tensor, label: str, adapter: PolicyAdapter | None = None
) -> dict[str, SplitResult]:
    """The goal on every held-out split of the task (paired seeds, the reported numbers)."""
    c = ctx.cfg
    return {
        s: evaluate_goal(
            adapter or ctx.adapter, ctx.spec, goal, s, c.eval_episodes, envs=c.envs, workers=c.workers,
            pool=c.pool, progress=ctx.progress, label=label,
        )
        for s in ctx.spec.eval
    }


def recorded_config(ctx: TuningContext, **extra: Any) -> dict[str, Any]:
    """The config stored with a goal: the tuning options, the task spec and the adapter's
    identity (options and config included), taken from the adapter itself."""
    identity = ctx.adapter.identity()
    return {
        "tune": ctx.cfg.to_dict(),
        "loss": ctx.cfg.loss_config().to_dict(),
        "task_spec": ctx.spec.to_dict(),
        "adapter_options": identity["adapter_options"],
        "adapter_config": identity["adapter_config"],
        "likelihood": identity["likelihood"],
        **extra,
    }


def store_stage(
    bank: Any,
    ctx: TuningContext,
    goal: torch.Tensor,
    *,
    method: str,
    metrics: dict[str, Any],
    parent: int | None = None,
    provenance: dict[str, Any] | None = None,
    **config: Any,
) -> int:
    """Put `goal` in the bank with everything that defines how it was made; returns its version."""
    rec = bank.put(
        ctx.spec.name,
        goal.detach().cpu().contiguous(),
        prompt=ctx.spec.prompt,
        adapter=ctx.adapter.name,
        policy_fingerprint=ctx.adapter.fingerprint,
        metrics=metrics,
        parent=parent,
        method=method,
        config=recorded_config(ctx, **config),
        provenance=provenance or {},
    )
    return rec.version


def split_metrics(results: dict[str, SplitResult]) -> dict[str, Any]:
    return {s: r.metric_record() for s, r in results.items()}


__all__ = [
    "Collected",
    "LabelledPairs",
    "PairSource",
    "RankedPairs",
    "TuningContext",
    "ValidationScores",
    "Verdict",
    "collect_stage",
    "evaluate_stage",
    "goal_label",
    "iteration_seeds",
    "open_rollout_set",
    "optimise_stage",
    "pair_stage",
    "recorded_config",
    "select_and_gate",
    "split_metrics",
    "store_stage",
]
