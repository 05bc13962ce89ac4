"""`goalbank reproduce`: the paper's experiments on the embedded default, into one report folder."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from goalbank.cli.common import console, err_console

DEFAULT_OUT = Path("reproduce-report")
#: the registry's names, listed here so `--help` imports no torch (a test checks they match)
EXPERIMENT_NAMES = (
    "gain_table", "dpo_vs_bc", "loss_ablation", "finetune_ood", "multitask", "continual", "peft_baselines", "prompt_robustness",
    "sample_efficiency",
)  # fmt: skip


def reproduce(
    out: Annotated[Path, typer.Option("--out", help="The report folder (report.md, results.json, PNGs, cells/).")] = DEFAULT_OUT,
    only: Annotated[list[str] | None, typer.Option("--only", help="Run only this experiment (repeatable): "
                                                    + ", ".join(EXPERIMENT_NAMES) + ".")] = None,
    quick: Annotated[bool, typer.Option("--quick", help="A small-budget smoke run: checks the pipeline, "
                                        "not the numbers.")] = False,
) -> None:
    """Reproduce the paper's experiments on BabyAI: gain table, DPO vs BC, loss ablation, full
    fine-tuning out of distribution, multi-task learning and an ensemble, continual learning (NCL, EWC, ER,
    KD), LoRA/BitFit/VeRA, initial-prompt robustness, sample
    efficiency. Every method gets the same data, checkpoint selection and hyperparameter sweep.
    Finished runs are kept under OUT/cells, so rerunning after an interruption redoes nothing."""
    from goalbank.progress import make_progress
    from goalbank.reproduce.config import ReproduceConfig, quick_config
    from goalbank.reproduce.registry import select
    from goalbank.reproduce.report import reproduce as run_reproduce

    experiments = select(only)
    cfg = quick_config() if quick else ReproduceConfig()
    command = " ".join(["goalbank", *sys.argv[1:]])
    with make_progress(err_console) as progress:
        done = run_reproduce(out, cfg, experiments, command, progress=progress, log=err_console.print)
    for name, result in done["results"].items():
        for v in result.get("verdicts", []):
            console.print(f"{name}: [bold]{v['label']}[/] — {v['claim']} ({v['wins']} better, {v['ties']} "
                          f"within noise, {v['losses']} worse)")  # fmt: skip
    console.print(f"report: {out / 'report.md'} ({len(done['computed'])} runs computed, the rest read back)")


def register(app: typer.Typer) -> None:
    """Add this module's command to the app."""
    app.command("reproduce")(reproduce)
