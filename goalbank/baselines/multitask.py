"""Multi-task learning baseline (the paper's MTL table): one policy fully fine-tuned on every
task's preference data at once, each task with its own prompt goal.

Each iteration collects every task's rollouts with the current policy (the shared protocol,
PGT's salt), pairs them per task, and minimises the sum of the per-task losses: the first task's
through the optimiser's own pairs, the others' as the trainable's penalty (the same machinery
ER uses, with weight T - 1, so the loss is Σ_k L_k). Every task holds out PGT's share of its
pairs, as PGT does; the first task's held-out pairs give the held-out loss. Checkpoints are
selected and gated on the validation seeds of every task together (`MultiTaskValidationScores`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from goalbank.baselines.continual_regularizers import RegularizedWeightsTrainable, remember
from goalbank.config import TuneConfig
from goalbank.errors import NoPreferenceSignalError
from goalbank.evaluate import evaluate_goal
from goalbank.optimize import split_pairs
from goalbank.protocol import PolicyAdapter
from goalbank.stages import (
    RankedPairs,
    TuningContext,
    ValidationScores,
    collect_iteration,
    optimise_select_gate,
    pair_stage,
)
from goalbank.tasks import TaskSpec
from goalbank.trainables import Trainable


@dataclass
class MultiTaskValidationScores(ValidationScores):
    """Per-episode validation results of every task, concatenated (paired across checkpoints)."""

    specs: Sequence[TaskSpec] = ()
    goals: dict[str, torch.Tensor] = field(default_factory=dict)

    def values(self, trainable: Trainable, snapshot: Any, label: str) -> np.ndarray:
        key = trainable.key(snapshot)
        if key not in self.cache:
            c = self.ctx.cfg
            with trainable.acting(snapshot) as (adapter, _goal):
                self.cache[key] = np.concatenate([
                    evaluate_goal(adapter, s, self.goals[s.name], "val", self.episodes, envs=c.envs,
                                  progress=self.ctx.progress, label=f"{label} ({s.name})").values
                    for s in self.specs
                ])  # fmt: skip
        return self.cache[key]


def multitask_iteration(adapter: PolicyAdapter, specs: Sequence[TaskSpec], goals: dict[str, torch.Tensor],
                        cfgs: dict[str, TuneConfig], lr: float, iteration: int, offsets: dict[str, int],
                        progress: Any = None) -> dict[str, Any]:
    """One joint iteration over every task (the policy is modified in place). A task whose
    rollouts give no preference signal this iteration sits it out; the others still train."""
    data, skipped = {}, {}
    for s in specs:
        ctx = TuningContext(s, adapter, replace(cfgs[s.name], lr=lr), progress, lambda _m: None)
        c = ctx.cfg
        collected = collect_iteration(ctx, goals[s.name], offsets[s.name], label="prompt", salt=f"train-{c.seed}-{iteration}")
        offsets[s.name] += len(collected.trajectories)
        try:
            data[s.name] = (ctx, collected, pair_stage(RankedPairs(c.pair_mode, c.pairs), collected, seed=c.seed * 1000 + iteration))
        except NoPreferenceSignalError as e:
            skipped[s.name] = e.message
    if not data:
        raise NoPreferenceSignalError(f"no task gave a preference signal in iteration {iteration}")
    first, *others = data
    ctx, collected, pairs = data[first]
    # the other tasks' training pairs (each holds out the share PGT holds out), each with its own goal
    memory = [remember(adapter, goals[t], data[t][1].trajectories, split_pairs(data[t][2], data[t][0].cfg)[0], "er",
                       ctx.cfg, keep=10**9) for t in others]  # fmt: skip
    trainable = RegularizedWeightsTrainable(adapter, goals[first], "er", float(len(others)), [m for m in memory if m],
                                            ctx.cfg)  # fmt: skip
    val = MultiTaskValidationScores(ctx, specs=list(specs), goals=goals)
    try:
        opt, verdict = optimise_select_gate(ctx, trainable, collected, pairs, val, iteration, label="weights (MTL)")
    except BaseException:
        trainable.finish(trainable.reference())
        raise
    trainable.finish(verdict.candidate)
    return {"outcome": verdict.outcome, "optimize": opt.summary(), "skipped": skipped,
            "pairs": {t: len(d[2]) for t, d in data.items()},
            "n_rollouts": {t: len(d[1].trajectories) for t, d in data.items()}}


__all__ = ["MultiTaskValidationScores", "multitask_iteration"]
