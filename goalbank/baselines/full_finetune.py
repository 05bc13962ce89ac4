"""Baseline: sequential full fine-tuning (the paper's "naive continual learning", NCL).

The same stages as PGT (goalbank.stages): the same rollouts per iteration, the same pairs,
the same loss, the same held-out pairs, checkpoint selection and validation gate. Only the
trainable differs: every policy weight is trained (`PolicyWeightsTrainable`) with the goal
fixed at the prompt's, and the policy before each update is the DPO reference. Each stage
overwrites the shared policy, which is what makes earlier tasks degrade.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from goalbank.config import TuneConfig
from goalbank.continual import CLMatrix, evaluate_all_tasks
from goalbank.errors import NoPreferenceSignalError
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
from goalbank.trainables import PolicyWeightsTrainable


def finetune_stage(
    adapter: PolicyAdapter,
    spec: TaskSpec,
    goal: torch.Tensor,
    cfg: TuneConfig,
    lr: float,
    iteration: int,
    progress: Any = None,
    seed_offset: int | None = None,
    trainable_factory: Callable[[PolicyAdapter, torch.Tensor], PolicyWeightsTrainable] = PolicyWeightsTrainable,
) -> dict[str, Any]:
    """One iteration on one task: collect with the current policy, pair, train its weights (all
    of them, or those `trainable_factory` picks), keep the selected checkpoint (in place)."""
    ctx = TuningContext(spec, adapter, replace(cfg, lr=lr), progress, lambda _msg: None)
    # PGT's salt (algorithm.run_iteration): from the same policy and goal, iteration 1 collects
    # exactly PGT's episodes, and pair_stage's seed draws the same pairs: equal data where it can be
    salt = f"train-{cfg.seed}-{iteration}"
    offset = (iteration - 1) * cfg.rollouts if seed_offset is None else seed_offset
    collected = collect_iteration(ctx, goal, offset, label="prompt", salt=salt)
    pairs = pair_stage(RankedPairs(cfg.pair_mode, cfg.pairs), collected, seed=cfg.seed * 1000 + iteration)
    trainable = trainable_factory(adapter, goal)
    try:
        opt, verdict = optimise_select_gate(ctx, trainable, collected, pairs, ValidationScores(ctx), iteration,
                                            label=f"weights ({spec.name})")
    except BaseException:
        trainable.finish(trainable.reference())  # never leave the policy half-trained
        raise
    trainable.finish(verdict.candidate)
    return {
        "data": (collected.trajectories, pairs),  # for a continual baseline's memory; not a summary
        "pairs": len(pairs),
        "n_rollouts": len(collected.trajectories),
        "n_success": int(sum(t.success for t in collected.trajectories)),
        "outcome": verdict.outcome,
        "optimize": opt.summary(),  # the held-out pairs' best epoch
        "checkpoint_selection": verdict.selection,  # the epoch the validation seeds kept
    }


def run_finetune_sequence(
    specs: Sequence[TaskSpec],
    adapter: PolicyAdapter,
    cfg: TuneConfig,
    *,
    lr: float = 1e-4,
    split: str = "id",
    episodes: int = 500,
    progress: Any = None,
) -> CLMatrix:
    """Sequential full fine-tuning over `specs`; `adapter` is modified in place (pass a fresh one)."""
    goals = {s.name: adapter.initial_goal(s.prompt).detach() for s in specs}
    rows: list[list[np.ndarray]] = []
    notes = []
    for spec in specs:
        used = 0
        for it in range(1, cfg.iterations + 1):
            try:
                info = finetune_stage(adapter, spec, goals[spec.name], cfg, lr, it, progress, seed_offset=used)
            except NoPreferenceSignalError as e:
                notes.append(f"{spec.name} iter {it}: stopped ({e.message})")
                break
            notes.append(f"{spec.name} iter {it}: {({k: v for k, v in info.items() if k != 'data'})}")
            used += info["n_rollouts"]
        rows.append(evaluate_all_tasks(adapter, specs, goals, cfg, split, episodes, progress, "(fine-tuned)"))
    return CLMatrix(
        method="sequential full fine-tuning (baseline)",
        tasks=[s.name for s in specs],
        values=rows,
        notes=notes,
    )
