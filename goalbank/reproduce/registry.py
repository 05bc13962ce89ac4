"""The experiments of `goalbank reproduce`: the paper's order (the report's, and the names `--only`
takes) and the order a run takes them in."""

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
#: the order a run takes them in, cheapest first (tuning runs at the full budget, cells another
#: experiment shares counted once, and each learning-rate sweep's grid before any edge steps):
#: a run cut short has then finished the most experiments. The report keeps the paper's order.
RUN_ORDER: tuple[str, ...] = (
    "gain_table",  # 24 runs of 3 iterations, 12 canonical-phrase scores
    "prompt_robustness",  # 20 runs and their prompts' validation scores
    "sample_efficiency",  # 24 runs of 1 iteration
    "dpo_vs_bc",  # 48 runs, 6 shared with the gain table
    "finetune_ood",  # 18 fine-tuning runs; PGT's are dpo_vs_bc's
    "loss_ablation",  # 108 runs of 1 iteration (6 per loss, task and seed)
    "continual",  # 38 sequences of 3 one-iteration stages
    "peft_baselines",  # 54 runs (LoRA, BitFit, VeRA)
    "multitask",  # 6 six-task fine-tunes, 18 more single-task fine-tunes, 24 more PGT runs
)


def select(only: list[str] | None) -> list[Experiment]:
    """The experiments to run, in RUN_ORDER."""
    if not only:
        return [EXPERIMENTS[n] for n in RUN_ORDER]
    unknown = [n for n in only if n not in EXPERIMENTS]
    if unknown:
        raise GoalbankError(f"unknown experiment {', '.join(map(repr, unknown))}",
                            hint=f"--only takes: {', '.join(EXPERIMENTS)}")  # fmt: skip
    return [EXPERIMENTS[n] for n in RUN_ORDER if n in only]


__all__ = ["EXPERIMENTS", "RUN_ORDER", "select"]
