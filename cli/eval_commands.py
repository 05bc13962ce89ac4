"""`goalbank eval`: prove that every stored goal still works; exit 1 on any regression."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from goalbank.cli.common import BankOption, JsonOption, console, err_console, open_bank, print_json
from rich.table import Table


def _fmt(e: Any) -> str:
    """An Estimate as `mean [lo, hi]`."""
    return f"{e.mean:.3f} [{e.lo:.3f}, {e.hi:.3f}]"


def _diff(d: Any) -> str:
    """A paired difference as `+mean [+lo, +hi]`, or `-` when there is none."""
    return f"{d.mean:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}]" if d else "-"


NUMERIC = {"score", "recorded", "Δ vs recorded", "changed", "prompt", "Δ vs prompt", "rel.", "canonical",
           "Δ vs canonical"}


def eval_columns(baseline: bool, canonical: bool, wide: bool) -> list[str]:
    """At 80 columns: the score, its change and the verdict (and with --baseline the gain over
    the prompt); --wide adds the ref, what was recorded, changed episodes and the rest."""
    if wide:
        cols = ["task", "split", "ref", "score", "recorded", "Δ vs recorded", "changed", "verdict"]
        cols += ["prompt", "Δ vs prompt", "rel."] if baseline else []
        return cols + (["canonical", "Δ vs canonical"] if canonical else [])
    return ["task", "split", "score", "Δ vs prompt" if baseline else "Δ vs recorded", "verdict"]


def split_cells(r: Any, s: Any) -> dict[str, str]:
    """Every column's cell for one task's split (the table picks the columns it shows)."""
    style = {"ok": "green", "improved": "blue", "regressed": "bold red", "unrecorded": "yellow"}
    rec = s.recorded
    mark = "" if s.comparison in ("paired", "") else " *"
    return {
        "task": r.task, "split": s.split, "ref": r.ref, "score": _fmt(s.estimate),
        "recorded": f"{rec['mean']:.3f} (n={rec.get('n', '?')})" if rec else "-",
        "Δ vs recorded": (_diff(s.diff) if s.diff else "CIs only") + mark if rec else "-",
        "changed": f"{s.changed_episodes}/{s.paired_episodes or s.estimate.n}" if s.changed_episodes is not None else "-",
        "verdict": f"[{style.get(s.verdict, 'white')}]{s.verdict}[/]" + mark,
        "prompt": _fmt(s.baseline) if s.baseline else "-",
        "Δ vs prompt": _diff(s.baseline_diff),
        "rel.": f"{100 * s.relative_improvement:+.0f}%" if s.relative_improvement is not None else "-",
        "canonical": _fmt(s.canonical) if s.canonical else "-",
        "Δ vs canonical": _diff(s.canonical_diff),
    }


def eval_table(results: list[Any], wide: bool = False) -> Table:
    """The 80-column table (or every column with `wide`); "paired seeds" only when true of every row."""
    splits = [s for r in results for s in r.splits]
    baseline = any(s.baseline is not None for s in splits)
    canonical = any(s.canonical is not None for s in splits)
    paired = all(s.comparison in ("paired", "") for s in splits)
    title = "goalbank eval (95% CI, paired seeds)" if paired else "goalbank eval (95% CI; * not fully paired, see below)"
    table = Table(title=title)
    cols = eval_columns(baseline, canonical, wide)
    for c in cols:
        table.add_column(c, overflow="fold", no_wrap=c in NUMERIC)  # a number is never split across lines
    for r in results:
        if r.status != "ok":
            cells = {c: "-" for c in cols} | {"task": r.task, "ref": r.ref, "verdict": "[bold red]error[/]"}
            table.add_row(*(cells[c] for c in cols))
            continue
        for s in r.splits:
            cells = split_cells(r, s)
            table.add_row(*(cells[c] for c in cols))
    return table


def eval_notes(results: list[Any], wide: bool) -> list[str]:
    """What the table cannot say in a cell: errors, partial pairing, the canonical phrase."""
    from rich.markup import escape

    notes = []
    for r in results:
        if r.status != "ok":
            notes.append(f"[bold red]{escape(r.task)}:[/] {escape(r.error or '')}"
                         + (f" [yellow]hint:[/] {escape(r.hint)}" if r.hint else ""))
        for s in r.splits:
            if s.comparison not in ("paired", ""):
                n = (s.recorded or {}).get("n", "?")
                how = ("recorded without per-episode values: CIs compared, not paired seeds"
                       if s.comparison == "ci-overlap"
                       else f"paired on the first {s.paired_episodes} of {n} recorded episodes (the same seeds)")
                notes.append(f"* {r.task} {s.split}: {how}")
            if s.canonical is not None and not wide:
                notes.append(f"{r.task} {s.split}: canonical phrase {_fmt(s.canonical)}, "
                             f"goal - canonical {_diff(s.canonical_diff)}")
    return notes


TasksOption = Annotated[list[str] | None, typer.Argument(help="Tasks to evaluate (or --all).")]
AllTasksOption = Annotated[bool, typer.Option("--all", help="Evaluate every task in the bank.")]
RefOption = Annotated[
        str | None, typer.Option(help="Alias to evaluate (default: prod if set, else latest).")
    ]
EpisodesOption = Annotated[
        int | None, typer.Option(help="Episodes per split (default: as recorded).")
    ]
BaselineOption = Annotated[
        bool, typer.Option(help="Also evaluate the raw-prompt goal (and the canonical phrase) on the same seeds; report the gain.")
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


def human_table(verdicts: list[Any]) -> Table:
    """People-ranked tasks: the deployed version's rating and its verdict against each version
    it was compared with (docs/labelling.md states the rule)."""
    table = Table(title="people-ranked tasks (blind comparisons, openskill mu ± sigma)")
    for col in ("task", "deployed", "rating", "against", "won/lost (p)", "verdict"):
        table.add_column(col, no_wrap=col != "task", overflow="fold")
    for v in verdicts:
        mine = f"{v.rating['mu']:.1f} ± {v.rating['sigma']:.1f}" if v.rating else "not rated yet"
        if not v.against:
            hint = f"goalbank label {v.task} --compare ..." if not v.rating else "-"
            table.add_row(v.task, v.ref.split(":")[1], mine, "-", "-", hint)
        for other, r in v.against.items():
            d = r.get("decisive")
            wins = f"{d['won']}/{d['lost']} ({d['sign_test_p']:.2g})" if d else "-"
            table.add_row(v.task, v.ref.split(":")[1], mine, f"{other.split(':')[1]} {r['mu']:.1f} ± {r['sigma']:.1f}",
                          wins, r["verdict"])
    return table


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
    wide: Annotated[bool, typer.Option("--wide", help="Show every column (ref, recorded, changed episodes, ...).")] = False,
    bank: BankOption = None,
    json_out: JsonOption = False,
) -> None:
    """Evaluate deployed goals on their recorded scenario sets; exit 1 if any regressed or failed a check."""
    from goalbank.cli.tune_commands import parse_options

    from goalbank.errors import GoalbankError
    from goalbank.evaluate import evaluate_bank, plot_eval
    from goalbank.human_eval import human_verdicts, is_people_ranked
    from goalbank.progress import make_progress

    if not all_tasks and not tasks:
        raise GoalbankError("name the tasks to evaluate, or pass --all", hint="goalbank eval --all")
    gb = open_bank(bank)
    names = gb.tasks() if all_tasks else list(tasks or [])
    people = [t for t in names if gb.has_task(t) and is_people_ranked(gb, t, ref)]
    replayed = [t for t in names if t not in people]
    humans = human_verdicts(gb, people, ref, [str(t) for t in trusted] if trusted else None)
    with make_progress(err_console) as progress:
        results = [] if people and not replayed else evaluate_bank(
            gb,
            replayed or (None if all_tasks else tasks),  # nothing at all: its own "no tasks" error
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
    png = plot_eval(results, plot) if plot and results else None
    failed = [r for r in results if r.failed] + [h for h in humans if h.failed]
    if json_out:
        print_json(
            {
                "ok": not failed,
                "results": [r.to_dict() for r in results],
                "people_ranked": [h.to_dict() for h in humans],
                "plot": str(png) if png else None,
            }
        )
    else:
        if results:
            console.print(eval_table(results, wide=wide))
            for note in eval_notes(results, wide):
                console.print(note, highlight=False)
        if humans:
            console.print(human_table(humans))
            for h in humans:
                if h.check_error:
                    console.print(f"[red]{h.ref}: {h.check_error}[/]", highlight=False)
        for r in results:
            if r.signature is not None:
                mark = "[green]signed[/]" if r.signature["status"] == "signed" else f"[red]{r.signature['status']}[/]"
                console.print(f"{r.ref}: signature {mark}")
        total = len(results) + len(humans)
        console.print(
            f"[green]all {total} task(s) ok[/]"
            if not failed
            else f"[bold red]{len(failed)} of {total} task(s) regressed, failed a check or lack a trusted signature[/]"
        )
    if failed:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("eval")(eval_cmd)
