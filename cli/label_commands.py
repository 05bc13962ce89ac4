"""`goalbank label`: the local labelling page for a people-ranked task's rollouts."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from goalbank.cli.common import BankOption, console, err_console, open_bank


def find_run(target: str, bank_path: Path | None, runs_root_dir: Path | None) -> Path:
    """TARGET as a run folder, or the newest run of task TARGET that awaits labels."""
    from goalbank.errors import GoalbankError
    from goalbank.run_folder import runs_root

    path = Path(target)
    if path.is_dir():
        return path
    root = runs_root(open_bank(bank_path), runs_root_dir) / target
    runs = sorted((p for p in root.glob("labelled-*") if (p / "to_label.jsonl").exists()),
                  key=lambda p: p.stat().st_mtime)
    if not runs:
        raise GoalbankError(f"no run of {target!r} awaits labels under {root}",
                            hint=f"run `goalbank tune {target}` first (a people-ranked task), or pass its run folder")
    return runs[-1]


def label(
    target: Annotated[str, typer.Argument(help="A run folder, or a people-ranked task (its newest run).")],
    rater: Annotated[str, typer.Option(help="Your name, recorded with every answer.")] = "",
    host: Annotated[str, typer.Option(help="Address to bind (keep 127.0.0.1 unless you mean it).")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port to serve on.")] = 8765,
    runs_root: Annotated[Path | None, typer.Option(help="Where run folders go (default: BANK/runs).",
                                                   envvar="GOALBANK_RUNS")] = None,
    bank: BankOption = None,
) -> None:
    """Serve a page showing two rollouts side by side, in sync; answers (left, right, equal,
    skip; keys arrow left/right/up/down, u to undo) go to RUN/labels.jsonl the moment they are
    given. Then `goalbank tune TASK --labels RUN/labels.jsonl`."""
    from urllib.parse import quote

    import uvicorn

    from goalbank.labelling.app import create_app
    from goalbank.labelling.session import session_for_run
    from goalbank.progress import bar, make_progress

    run = find_run(target, bank, runs_root)
    with make_progress(err_console) as progress, bar(progress, "frames", 0) as advance:
        session = session_for_run(run, advance)
    if host not in ("127.0.0.1", "localhost", "::1"):
        err_console.print(f"[yellow]binding {host}: anyone who can reach it and has the token can label[/]")
    url = f"http://{host}:{port}/?token={session.token}" + (f"&rater={quote(rater)}" if rater else "")
    console.print(f"labelling {len(session.items)} rollouts of {session.title}: open {url}", highlight=False,
                  soft_wrap=True)
    console.print(f"labels: {session.store.path} (Ctrl-C stops; a restart resumes)", highlight=False, soft_wrap=True)
    uvicorn.run(create_app(session), host=host, port=port, log_level="warning")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command()(label)
