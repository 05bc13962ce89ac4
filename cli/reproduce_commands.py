"""`goalbank reproduce`: the paper's experiments on the embedded default, into one report folder."""

from __future__ import annotations

import os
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
    workers: Annotated[int, typer.Option("--workers", min=1, help="Processes sharing OUT, each claiming the "
                                         "runs it computes (one per core is best; extra workers log to "
                                         "OUT/workers/).")] = 1,
) -> None:
    """Reproduce the paper's experiments on BabyAI: gain table, DPO vs BC, loss ablation, full
    fine-tuning out of distribution, multi-task learning and an ensemble, continual learning (NCL, EWC, ER,
    KD), LoRA/BitFit/VeRA, initial-prompt robustness, sample
    efficiency. Every method gets the same data, checkpoint selection and hyperparameter sweep.
    Finished runs are kept under OUT/cells, so rerunning after an interruption redoes nothing."""
    from goalbank.reproduce.config import ReproduceConfig, quick_config
    from goalbank.reproduce.registry import select
    from goalbank.reproduce.workers import COMMAND_ENV

    experiments = select(only)
    cfg = quick_config() if quick else ReproduceConfig()
    command = os.environ.get(COMMAND_ENV) or " ".join(["goalbank", *sys.argv[1:]])  # a worker records the typed one
    done = run_with_workers(out, cfg, experiments, command, workers, [*(f"--only={n}" for n in only or []),
                                                                      *(["--quick"] if quick else [])])
    for name, result in done["results"].items():
        for v in result.get("verdicts", []):
            console.print(f"{name}: [bold]{v['label']}[/] — {v['claim']} ({v['wins']} better, {v['ties']} "
                          f"within noise, {v['losses']} worse)")  # fmt: skip
    console.print(f"report: {out / 'report.md'} ({len(done['computed'])} runs computed by this process, the rest "
                  "read back or left to other workers)")


def run_with_workers(out: Path, cfg, experiments: list, command: str, workers: int, args: list[str]) -> dict:
    """This process is worker 1; `workers - 1` more run the same command on OUT beside it. If
    this one is interrupted (Ctrl-C or SIGTERM), the others are stopped too."""
    import signal

    import torch

    from goalbank.progress import make_progress
    from goalbank.reproduce.report import reproduce as run_reproduce
    from goalbank.reproduce.workers import finish_workers, start_workers, stop_workers, threads_per_worker
    from goalbank.threads import usable_cores

    threads = threads_per_worker(workers, usable_cores())
    others: list = []
    if workers > 1:
        out.mkdir(parents=True, exist_ok=True)
        torch.set_num_threads(threads)
        # SIGTERM unwinds as Ctrl-C does; not SIGINT's own handler, which a shell script's background
        # job has set to "ignore" (copying it made such a command immune to SIGTERM)
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        if workers > 1:
            start_workers(out, args, workers - 1, threads, command, others)
            err_console.print(f"{workers} workers on {out} ({threads} thread(s) each); the others log to {out / 'workers'}")
        with make_progress(err_console) as progress:
            done = run_reproduce(out, cfg, experiments, command, progress=progress, log=err_console.print)
        finish_workers(others)
    except BaseException:
        stop_workers(others)
        raise
    return done


def register(app: typer.Typer) -> None:
    """Add this module's command to the app."""
    app.command("reproduce")(reproduce)
