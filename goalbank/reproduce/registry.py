"""The experiments of `goalbank reproduce`, in the paper's order (`--only` takes these names)."""

from __future__ import annotations

from goalbank.errors import GoalbankError
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.experiments import (
    continual,
    dpo_vs_bc,
    finetune_ood,
    gain_table,
    loss_ablation,
    multitask,
    peft_baselines,
    prompt_robustness,
    sample_efficiency,
)

EXPERIMENTS: dict[str, Experiment] = {
    m.EXPERIMENT.name: m.EXPERIMENT
    for m in (gain_table, dpo_vs_bc, loss_ablation, finetune_ood, multitask, continual, peft_baselines, prompt_robustness,
              sample_efficiency)
}  # fmt: skip


def select(only: list[str] | None) -> list[Experiment]:
    if not only:
        return list(EXPERIMENTS.values())
    unknown = [n for n in only if n not in EXPERIMENTS]
    if unknown:
        raise GoalbankError(f"unknown experiment {', '.join(map(repr, unknown))}",
                            hint=f"--only takes: {', '.join(EXPERIMENTS)}")  # fmt: skip
    return [EXPERIMENTS[n] for n in only]


__all__ = ["EXPERIMENTS", "select"]
