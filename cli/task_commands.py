"""Discovery: `goalbank tasks` and `goalbank adapters`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from goalbank.cli.common import JsonOption, console, print_json
from rich.table import Table

TasksDirOption = Annotated[
    list[Path] | None,
    typer.Option("--tasks-dir", help="Extra folder of task specs (*.toml); also $GOALBANK_TASKS."),
]


def register(app: typer.Typer) -> None:
    @app.command()
    def tasks(tasks_dir: TasksDirOption = None, json_out: JsonOption = False) -> None:
        """List task specs and what each needs (adapter, extras, weights)."""
        from goalbank.registry import families, get_family
        from goalbank.tasks import available_tasks, load_task_file

        rows = []
        all_families = families()
        for name, path in sorted(available_tasks(tasks_dir).items()):
            spec = load_task_file(path)
            fam = get_family(spec.family)
            missing = fam.problems(spec)  # e.g. the Minecraft engine, Java, a virtual display
            also = sorted(n for n, f in all_families.items() if f.env == fam.env and n != fam.name)
            rows.append(
                {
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
            )
        if json_out:
            return print_json(rows)
        from rich.markup import escape

        table = Table(title="tasks")
        for col in ("task", "adapter", "metric", "prompt", "needs", "ready"):
            table.add_column(col, overflow="fold")
        for r in rows:
            needs = ", ".join(
                filter(
                    None,
                    [
                        f"goalbank[{r['extra']}]" if r["extra"] else "",
                        r["weights"] if r["weights"] != "none" else "",
                        *r["needs"],
                    ],
                )
            )
            ready = "[green]yes[/]" if r["ready"] else f"[red]no[/] ({escape('; '.join(r['missing']))})"
            adapter = r["family"] + (f" (or {', '.join(r['also_runs_with'])})" if r["also_runs_with"] else "")
            metric = r["metric"] + (" (people rank)" if r["ranking"] == "human" else "")
            prompt = r["prompt"] if len(r["prompt"] or "") <= 48 else r["prompt"][:47] + "…"
            table.add_row(r["name"], adapter, metric, escape(prompt or "-"), escape(needs or "-"), ready)
        console.print(table)
        return None

    @app.command()
    def adapters(json_out: JsonOption = False) -> None:
        """List registered adapter families and whether their dependencies are installed."""
        from rich.markup import escape

        from goalbank.registry import families

        rows = []
        for f in families().values():
            missing = f.problems()
            rows.append(
                {
                    "name": f.name,
                    "description": f.description,
                    "extra": f.extra,
                    "weights": f.weights,
                    "requires": list(f.requires),
                    "missing": missing,
                    "ready": not missing,
                }
            )
        if json_out:
            return print_json(rows)
        table = Table(title="adapters")
        for col in ("adapter", "description", "install", "weights", "ready"):
            table.add_column(col, overflow="fold")
        for r in rows:
            table.add_row(
                r["name"],
                escape(r["description"]),
                escape(f"goalbank[{r['extra']}]") if r["extra"] else "core",
                escape(r["weights"]),
                "[green]yes[/]" if r["ready"] else f"[red]no[/] ({escape('; '.join(r['missing']))})",
            )
        console.print(table)
        return None
