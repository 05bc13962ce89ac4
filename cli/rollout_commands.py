"""`goalbank export-dataset`: recorded rollouts as a LeRobotDataset v3, for the ecosystem's tools."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from goalbank.cli.common import JsonOption, console, print_json


def export_dataset(
    rollouts: Annotated[
        Path, typer.Argument(help="A rollout set, e.g. BANK/runs/TASK/RUN/iter-1/rollouts.")
    ],
    out: Annotated[Path, typer.Argument(help="Dataset folder to create (must not exist).")],
    repo_id: Annotated[str, typer.Option(help="The dataset's repo id (kept in its metadata).")] = (
        "goalbank/rollouts"
    ),
    fps: Annotated[int, typer.Option(help="Frames per second recorded in the dataset.")] = 10,
    task: Annotated[
        str | None, typer.Option(help="Task text per frame (default: the rollouts' task).")
    ] = None,
    json_out: JsonOption = False,
) -> None:
    """Export rollouts as a LeRobotDataset v3; goal version and success go to goalbank_index.json."""
    from goalbank.registry import get_family

    get_family("smolvla").require()  # the lerobot extra
    from goalbank.adapters.lerobot_envs.export import export_lerobot_dataset, read_index

    root = export_lerobot_dataset(rollouts, out, repo_id=repo_id, fps=fps, task=task)
    index = read_index(root)
    if json_out:
        return print_json({"root": str(root), "index": index})
    n = len(index["episodes"])
    console.print(f"wrote {n} episodes to {root} (LeRobotDataset v3; side index goalbank_index.json)")
    return None


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("export-dataset")(export_dataset)
