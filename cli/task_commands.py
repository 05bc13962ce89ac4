"""Discovery: `goalbank tasks` and `goalbank adapters`.

Both only read task specs and each family's light `FAMILY` declaration, so neither imports
torch nor a simulator (tests/test_plugins.py checks). A plug-in that fails to load is listed
with its error rather than hidden, and never stops the others from being listed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from goalbank.cli.common import JsonOption, console, err_console, print_json
from rich.table import Table

TasksDirOption = Annotated[
    list[Path] | None,
    typer.Option("--tasks-dir", help="Extra folder of task specs (*.toml); also $GOALBANK_TASKS."),
]


def _task_row(name: str, path: Path, spec: Any, families: dict[str, Any]) -> dict[str, Any]:
    """One task: what runs it and whether it can run here."""
    fam = families[spec.family]
    missing = fam.problems(spec)  # e.g. the Minecraft engine, Java, a virtual display
    also = sorted(n for n, f in families.items() if f.env == fam.env and n != fam.name)
    return {
        "name": name,
        "family": spec.family,
        "also_runs_with": also,
        "ranking": spec.ranking,
        "metric": spec.metric,
        "max_steps": spec.max_steps,
        "prompt": spec.prompt.get("text", spec.prompt.get("path")),
        "canonical_prompt": spec.canonical_prompt,
        "splits": ["train", *spec.eval],
        "extra": fam.extra,
        "weights": fam.weights,
        "needs": list(spec.needs),
        "missing": missing,
        "ready": not missing,
        "path": str(path),
    }


def _broken_task_row(name: str, path: Path, spec: Any, plugin: Any) -> dict[str, Any]:
    """A task whose family's plug-in failed to load: listed, not ready, with the reason."""
    return {
        "name": name,
        "family": spec.family,
        "also_runs_with": [],
        "ranking": spec.ranking,
        "metric": spec.metric,
        "max_steps": spec.max_steps,
        "prompt": spec.prompt.get("text", spec.prompt.get("path")),
        "canonical_prompt": spec.canonical_prompt,
        "splits": ["train", *spec.eval],
        "extra": None,
        "weights": "none",
        "needs": list(spec.needs),
        "missing": [plugin.as_error().message],
        "ready": False,
        "path": str(path),
    }


def _warn_broken(plugins: tuple[Any, ...]) -> None:
    from rich.markup import escape

    for plugin in plugins:
        err_console.print(
            f"[yellow]warning:[/] adapter plug-in {escape(plugin.name)!r} failed to load "
            f"({escape(plugin.error)}); see `goalbank adapters`",
            highlight=False,
        )


def _family_needs(r: dict[str, Any]) -> str:
    extra = f"goalbank[{r['extra']}]" if r["extra"] else ""
    weights = r["weights"] if r["weights"] != "none" else ""
    return ", ".join(filter(None, [extra, weights]))


def _print_tasks_table(rows: list[dict[str, Any]], wide: bool = False) -> None:
    """One line per task at 80 columns (task, adapter, readiness as a mark); `wide` adds the
    other adapters, metric, prompt and the task's own needs. What a family needs and why a task
    cannot run here are printed once each under the table (every Minecraft task shares them)."""
    from rich import box
    from rich.markup import escape

    table = Table(title="tasks", box=box.SIMPLE_HEAD, pad_edge=False)
    cols = ("task", "adapter", "metric", "prompt", "needs", "ready") if wide else ("task", "adapter", "ready")
    for col in cols:
        table.add_column(col, overflow="fold", no_wrap=col in ("task", "ready"))
    reasons: dict[str, int] = {}
    family_needs: dict[str, str] = {}
    for r in rows:
        if r["ready"]:
            ready = "[green]yes[/]"
        else:
            why = "; ".join(m.replace(f" for task {r['name']}", "") for m in r["missing"])  # shared by tasks
            ready = f"[red]no[/] [{reasons.setdefault(why, len(reasons) + 1)}]"
        if needs := _family_needs(r):
            family_needs[r["family"]] = needs
        if not wide:
            table.add_row(r["name"], r["family"], ready)
            continue
        adapter = r["family"] + (f" (or {', '.join(r['also_runs_with'])})" if r["also_runs_with"] else "")
        metric = r["metric"] + (" (people rank)" if r["ranking"] == "human" else "")
        prompt = r["prompt"] if len(r["prompt"] or "") <= 48 else r["prompt"][:47] + "…"
        table.add_row(r["name"], adapter, metric, escape(prompt or "-"), escape(", ".join(r["needs"]) or "-"), ready)
    console.print(table)
    for family, needs in family_needs.items():
        console.print(f"{family} needs {escape(needs)}", highlight=False)
    for why, k in reasons.items():
        console.print(f"[{k}] {escape(why)}", highlight=False)
    if not wide:
        console.print("[dim]--wide adds metric, prompt and needs; --json gives everything[/]", highlight=False)


def _family_row(name: str, family: Any, package: str | None) -> dict[str, Any]:
    missing = family.problems()
    return {
        "name": name,
        "description": family.description,
        "package": package,
        "extra": family.extra,
        "weights": family.weights,
        "requires": list(family.requires),
        "missing": missing,
        "ready": not missing,
        "broken": False,
        "error": None,
    }


def _broken_row(plugin: Any) -> dict[str, Any]:
    return {
        "name": plugin.name,
        "description": f"broken plug-in: {plugin.target} did not load",
        "package": plugin.distribution,
        "extra": None,
        "weights": "none",
        "requires": [],
        "missing": [plugin.error],
        "ready": False,
        "broken": True,
        "error": plugin.error,
    }


def _print_adapters_table(rows: list[dict[str, Any]]) -> None:
    from rich.markup import escape

    table = Table(title="adapters")
    for col in ("adapter", "description", "package", "install", "weights", "ready"):
        table.add_column(col, overflow="fold")
    for r in rows:
        if r["broken"]:
            ready = f"[red]broken[/] ({escape(r['error'])})"
        elif r["ready"]:
            ready = "[green]yes[/]"
        else:
            ready = f"[red]no[/] ({escape('; '.join(r['missing']))})"
        table.add_row(
            r["name"],
            escape(r["description"]),
            escape(r["package"] or "-"),
            escape(f"goalbank[{r['extra']}]") if r["extra"] else "core",
            escape(r["weights"]),
            ready,
        )
    console.print(table)


def tasks(
    tasks_dir: TasksDirOption = None,
    family: Annotated[str | None, typer.Option("--family", help="Only tasks this adapter family runs.")] = None,
    ready: Annotated[bool, typer.Option("--ready", help="Only tasks that can run on this machine (with their own adapter).")] = False,
    wide: Annotated[bool, typer.Option("--wide", help="Also show metric, prompt and needs.")] = False,
    json_out: JsonOption = False,
) -> None:
    """List task specs, which adapter runs each and whether it can run here."""
    from goalbank.registry import broken_plugins, families
    from goalbank.tasks import available_tasks, check_with_family, read_task_file

    all_families = families()
    _warn_broken(broken_plugins())
    if family is not None and family not in all_families:
        from goalbank.errors import NotFoundError

        raise NotFoundError(f"unknown adapter family {family!r}", hint=f"known: {', '.join(sorted(all_families))}")
    # a broken entry point whose name a working family also has does not stop that family
    broken = {p.name: p for p in broken_plugins() if p.name not in all_families}
    rows = []
    for name, path in sorted(available_tasks(tasks_dir).items()):
        spec = read_task_file(path)
        plugin = broken.get(spec.family)
        if plugin is not None:
            rows.append(_broken_task_row(name, path, spec, plugin))
        else:
            rows.append(_task_row(name, path, check_with_family(spec), all_families))
    if family is not None:
        rows = [r for r in rows if family in (r["family"], *r["also_runs_with"])]
    if ready:
        rows = [r for r in rows if r["ready"]]
    if json_out:
        return print_json(rows)
    _print_tasks_table(rows, wide=wide)
    return None


def adapters(json_out: JsonOption = False) -> None:
    """List adapter families (built-in and plug-ins), whether their dependencies are
    installed, and any plug-in that failed to load."""
    from goalbank.registry import discover

    found = discover()
    rows = [_family_row(n, f, found.packages.get(n)) for n, f in sorted(found.families.items())]
    rows += [_broken_row(p) for p in found.broken]
    if json_out:
        return print_json(rows)
    _print_adapters_table(rows)
    return None


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command()(tasks)
    app.command()(adapters)
