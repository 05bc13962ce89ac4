"""`goalbank score`: how well a phrasing steers the policy, before (or instead of) tuning."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from goalbank.cli.common import JsonOption, console, err_console, print_json
from goalbank.cli.task_commands import TasksDirOption
from rich.table import Table


def _ci(e: Any) -> str:
    """An Estimate as `mean [lo, hi]`, kept on one line by the table."""
    return f"{e.mean:.3f} [{e.lo:.3f}, {e.hi:.3f}]"


def score_table(scores: list[Any], episodes: int) -> Table:
    """One row per phrase and split; numbers never wrap, the phrase folds."""
    from rich.markup import escape

    table = Table(title=f"goalbank score ({episodes} paired held-out episodes per split, 95% CI)")
    table.add_column("phrase", overflow="fold")
    for col in ("split", "score", "Δ vs prompt", "rel."):
        table.add_column(col, no_wrap=True)  # a number is never split across lines
    for s in scores:
        d = s.diff_vs_prompt
        phrase = f"{escape(s.text)} [dim]({s.label})[/]" if s.label != "phrase" else escape(s.text)
        table.add_row(phrase, s.split, _ci(s.estimate), f"{d.mean:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}]" if d else "-",
                      f"{100 * s.relative:+.0f}%" if s.relative is not None else "-")
    return table


def score(
    task: Annotated[str, typer.Argument(help="Task name (see `goalbank tasks`) or path to a task .toml.")],
    phrases: Annotated[list[str] | None, typer.Argument(help="Phrasings to score besides the prompt.")] = None,
    episodes: Annotated[int | None, typer.Option(help="Held-out episodes per split (default: the tune's).")] = None,
    canonical: Annotated[bool, typer.Option(help="Also score the spec's canonical phrase.")] = True,
    paraphrases: Annotated[bool, typer.Option(help="Also score the spec's paraphrases.")] = False,
    envs: Annotated[int, typer.Option(help="Parallel environments.")] = 64,
    workers: Annotated[int, typer.Option(help="Environment worker processes (0: in-process).")] = 0,
    adapter_option: Annotated[
        list[str] | None, typer.Option("--adapter-option", "-O", help="key=value for the adapter.")
    ] = None,
    adapter_name: Annotated[
        str | None, typer.Option("--adapter", help="Run the task with another family in the same env.")
    ] = None,
    tasks_dir: TasksDirOption = None,
    plot: Annotated[Path | None, typer.Option(help="Also write a PNG of the scores.")] = None,
    json_out: JsonOption = False,
) -> None:
    """Score TASK's prompt, its canonical phrase and any PHRASES on held-out seeds, each paired
    with the prompt (the same seeds and statistics as a tune's final evaluation); stores nothing."""
    from goalbank.cli.tune_commands import parse_options

    from goalbank.config import TuneConfig
    from goalbank.errors import GoalbankError
    from goalbank.phrase_scores import phrases_to_score, plot_scores, score_phrases
    from goalbank.progress import make_progress
    from goalbank.registry import get_family
    from goalbank.tasks import load_task, with_family

    if episodes is not None and episodes <= 0:
        raise GoalbankError(f"--episodes must be positive, got {episodes}", hint="e.g. --episodes 500")
    if envs < 1 or workers < 0:
        raise GoalbankError(f"--envs must be at least 1 and --workers at least 0 (got {envs}, {workers})",
                            hint="e.g. --envs 64 --workers 0")
    spec = with_family(load_task(task, tasks_dir), adapter_name)
    family = get_family(spec.family)
    family.check_ready(spec)
    todo = phrases_to_score(spec, list(phrases or []), canonical=canonical, paraphrases=paraphrases)
    adapter = family.build_adapter(spec, parse_options(adapter_option))
    n = episodes or TuneConfig.resolve(adapter, spec.tuning).eval_episodes
    with make_progress(err_console) as progress:
        scores = score_phrases(spec, adapter, todo, n, envs=envs, workers=workers, progress=progress)
    png = plot_scores(scores, plot, spec.name) if plot else None
    if plot and png is None:
        err_console.print("[yellow]no plot written: matplotlib is not installed (pip install goalbank[demo])[/]")
    if json_out:
        return print_json({"task": spec.name, "episodes": n, "scores": [s.to_dict() for s in scores],
                           "plot": str(png) if png else None})
    console.print(score_table(scores, n))
    if png:
        console.print(f"plot: {png}")
    return None


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command()(score)
