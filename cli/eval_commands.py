"""`goalbank eval`: prove that every stored goal still works; exit 1 on any regression."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from goalbank.cli.common import BankOption, JsonOption, console, err_console, open_bank, print_json
from rich.table import Table


def _fmt(e) -> str:  # Estimate
    return f"{e.mean:.3f} [{e.lo:.3f}, {e.hi:.3f}]"


def eval_table(results) -> Table:
    baseline = any(s.baseline is not None for r in results for s in r.splits)
    table = Table(title="goalbank eval (95% CI, paired seeds)")
    cols = ["task", "split", "ref", "score", "recorded", "Δ vs recorded", "changed", "verdict"]
    if baseline:
        cols += ["prompt", "Δ vs prompt", "rel."]
    for c in cols:
        table.add_column(c, overflow="fold")
    style = {"ok": "green", "improved": "blue", "regressed": "bold red", "unrecorded": "yellow"}
    for r in results:
        if r.status != "ok":
            table.add_row(
                r.task,
                "-",
                r.ref,
                "-",
                "-",
                "-",
                "-",
                f"[bold red]error[/]: {r.error}",
                *([""] * (3 if baseline else 0)),
            )
            continue
        for s in r.splits:
            rec = s.recorded
            row = [
                r.task,
                s.split,
                r.ref,
                _fmt(s.estimate),
                f"{rec['mean']:.3f} (n={rec.get('n', '?')})" if rec else "-",
                f"{s.diff.mean:+.3f} [{s.diff.lo:+.3f}, {s.diff.hi:+.3f}]" if s.diff else "-",
                f"{s.changed_episodes}/{s.estimate.n}" if s.changed_episodes is not None else "-",
                f"[{style.get(s.verdict, 'white')}]{s.verdict}[/]",
            ]
            if baseline:
                d = s.baseline_diff
                row += [
                    _fmt(s.baseline) if s.baseline else "-",
                    f"{d.mean:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}]" if d else "-",
                    f"{100 * s.relative_improvement:+.0f}%" if s.relative_improvement is not None else "-",
                ]
            table.add_row(*row)
    return table


TasksOption = Annotated[list[str] | None, typer.Argument(help="Tasks to evaluate (or --all).")]
AllTasksOption = Annotated[bool, typer.Option("--all", help="Evaluate every task in the bank.")]
RefOption = Annotated[
        str | None, typer.Option(help="Alias to evaluate (default: prod if set, else latest).")
    ]
EpisodesOption = Annotated[
        int | None, typer.Option(help="Episodes per split (default: as recorded).")
    ]
BaselineOption = Annotated[
        bool, typer.Option(help="Also evaluate the raw-prompt goal; report the gain.")
    ]
AllowMismatchOption = Annotated[
        bool, typer.Option(help="Evaluate even if the policy fingerprint changed.")
    ]
AdapterOptionOption = Annotated[
        list[str] | None, typer.Option("--adapter-option", "-O", help="key=value for the adapter.")
    ]
WorkersOption = Annotated[int, typer.Option(help="Environment worker processes (0: in-process).")]
PoolOption = Annotated[
        str, typer.Option(help="Worker kind with --workers: process (default) or ray.")
    ]
PlotOption = Annotated[Path | None, typer.Option(help="Write a PNG of scores and CIs.")]
TrustedOption = Annotated[
        list[Path] | None,
        typer.Option("--trusted", help="Trusted-keys file: report signatures, and fail a goal without a valid one."),
    ]


def eval_cmd(
    tasks: TasksOption = None,
    all_tasks: AllTasksOption = False,
    ref: RefOption = None,
    episodes: EpisodesOption = None,
    baseline: BaselineOption = False,
    allow_mismatch: AllowMismatchOption = False,
    adapter_option: AdapterOptionOption = None,
    envs: Annotated[int, typer.Option(help="Parallel environments.")] = 64,
    workers: WorkersOption = 0,
    pool: PoolOption = "process",
    plot: PlotOption = None,
    trusted: TrustedOption = None,
    bank: BankOption = None,
    json_out: JsonOption = False,
) -> None:
    """Evaluate deployed goals on their recorded scenario sets; exit 1 if any regressed or failed a check."""
    from goalbank.cli.tune_commands import parse_options

    from goalbank.errors import GoalbankError
    from goalbank.evaluate import evaluate_bank, plot_eval
    from goalbank.progress import make_progress

    if not all_tasks and not tasks:
        raise GoalbankError("name the tasks to evaluate, or pass --all", hint="goalbank eval --all")
    gb = open_bank(bank)
    with make_progress(err_console) as progress:
        results = evaluate_bank(
            gb,
            None if all_tasks else tasks,
            alias=ref,
            episodes=episodes,
            baseline=baseline,
            allow_mismatch=allow_mismatch,
            adapter_options=parse_options(adapter_option),
            envs=envs,
            workers=workers,
            pool=pool,
            progress=progress,
            trusted_keys=[str(t) for t in trusted] if trusted else None,
        )
    png = plot_eval(results, plot) if plot else None
    failed = [r for r in results if r.failed]
    if json_out:
        print_json(
            {
                "ok": not failed,
                "results": [r.to_dict() for r in results],
                "plot": str(png) if png else None,
            }
        )
    else:
        console.print(eval_table(results))
        for r in results:
            if r.status != "ok" and r.hint:
                console.print(f"[yellow]{r.task}:[/] {r.hint}")
            if r.signature is not None:
                mark = "[green]signed[/]" if r.signature["status"] == "signed" else f"[red]{r.signature['status']}[/]"
                console.print(f"{r.ref}: signature {mark}")
        console.print(
            f"[green]all {len(results)} task(s) ok[/]"
            if not failed
            else f"[bold red]{len(failed)} of {len(results)} task(s) regressed, failed a check or lack a trusted signature[/]"
        )
    if failed:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("eval")(eval_cmd)
