"""`goalbank label`: the local labelling page for a people-ranked task's rollouts."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from goalbank.cli.common import BankOption, console, err_console, open_bank
from rich.table import Table


def find_run(target: str, bank_path: str | Path | None, runs_root_dir: Path | None) -> Path:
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


def ratings_table(result: dict) -> Table:
    from goalbank.bank.ratings import verdict

    table = Table(title=f"people's ratings ({result['labels']} answers, {len(result['raters'])} rater(s); "
                        f"{result['rating_rule']})")
    for col in ("version", "mu", "sigma", "ordinal", "comparisons"):
        table.add_column(col, no_wrap=True)
    for v, r in sorted(result["ratings"].items()):
        table.add_row(f"v{v}", f"{r['mu']:.2f}", f"{r['sigma']:.2f}", f"{r['ordinal']:.2f}", str(r["games"]))
    if len(result["ratings"]) == 2:
        (va, a), (vb, b) = sorted(result["ratings"].items(), reverse=True)
        table.caption = f"v{va} vs v{vb}: {verdict(a, b)} (mu difference against twice the combined sigma)"
        if "decisive" in result:
            table.caption += "\n" + decisive_line(result["decisive"])
    return table


def decisive_line(decisive: dict) -> str:
    """The sign test beside the ratings: who won the comparisons that had a winner."""
    wins = " vs ".join(f"{v} {n}" for v, n in sorted(decisive["wins"].items(), key=lambda kv: -kv[1]))
    return f"decisive wins {wins}, {decisive['draws']} equal; sign test p = {decisive['sign_test_p']:.3g}"


def prepare_compare(task: str, refs: list[str], episodes: int, split: str, bank_path: str | Path | None,
                    runs_root_dir: Path | None):  # -> (folder, LabelSession)
    from goalbank.errors import GoalbankError
    from goalbank.labelling.compare import collect_versions, compare_folder, compare_session
    from goalbank.progress import bar, make_progress
    from goalbank.run_folder import runs_root

    if len(refs) != 2:
        raise GoalbankError(f"--compare takes two versions, got {len(refs)}",
                            hint=f"e.g. goalbank label {task} --compare {task}:v1 --compare {task}@prod")
    gb = open_bank(bank_path)
    exact = [f"{t}:v{v}" for t, v in (gb.resolve(r) for r in refs)]
    if any(not e.startswith(f"{task}:") for e in exact) or exact[0] == exact[1]:
        raise GoalbankError(f"compare two different versions of {task}, got {', '.join(exact)}",
                            hint=f"e.g. --compare {task}:v1 --compare {task}:v2")
    folder = compare_folder(runs_root(gb, runs_root_dir), task, exact, split, episodes)
    with make_progress(err_console) as progress, bar(progress, "rollouts and frames", 2 * episodes) as advance:
        body = collect_versions(gb, exact, split, episodes, folder, advance)
        session = compare_session(folder, body)
    return folder, session


def label(
    target: Annotated[str, typer.Argument(help="A run folder, or a people-ranked task (its newest run).")],
    compare: Annotated[list[str] | None, typer.Option(
        help="Compare two versions of TASK blind (give it twice); the ratings go to the bank.")] = None,
    episodes: Annotated[int, typer.Option(help="Seeds per version in a --compare session.")] = 40,
    split: Annotated[str, typer.Option(help="The held-out split a --compare session plays.")] = "id",
    rater: Annotated[str, typer.Option(help="Your name, recorded with every answer.")] = "",
    pairs: Annotated[str, typer.Option(
        help="A tuning round's pair rule: uncertain (the pair the ratings are least sure of) | balanced "
             "(each rollout judged about equally often, against one of the least-judged it has not met).")] = "uncertain",
    host: Annotated[str, typer.Option(help="Address to bind (keep 127.0.0.1 unless you mean it).")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port to serve on.")] = 8765,
    runs_root: Annotated[Path | None, typer.Option(help="Where run folders go (default: BANK/runs).",
                                                   envvar="GOALBANK_RUNS")] = None,
    bank: BankOption = None,
) -> None:
    """Serve a page showing two rollouts side by side, in sync; answers (left, right, equal,
    skip; keys arrow left/right/up/down, u to undo) go to RUN/labels.jsonl the moment they are
    given. Then `goalbank tune TASK --labels RUN/labels.jsonl`. With --compare A --compare B,
    the page shows A's and B's episode of the same seed, blind, and the ratings go to the bank
    when the server stops."""
    from urllib.parse import quote

    import uvicorn

    from goalbank.errors import GoalbankError
    from goalbank.labelling.app import create_app
    from goalbank.labelling.choice import PAIR_RULES
    from goalbank.labelling.session import session_for_run
    from goalbank.progress import bar, make_progress

    if pairs not in PAIR_RULES:
        raise GoalbankError(f"unknown pair rule {pairs!r}", hint=f"use --pairs {' or --pairs '.join(PAIR_RULES)}")
    folder = None
    if compare:
        folder, session = prepare_compare(target, compare, episodes, split, bank, runs_root)
    else:
        run = find_run(target, bank, runs_root)
        with make_progress(err_console) as progress, bar(progress, "frames", 0) as advance:
            session = session_for_run(run, advance)
        session.pair_rule = pairs
    if host not in ("127.0.0.1", "localhost", "::1"):
        err_console.print(f"[yellow]binding {host}: anyone who can reach it and has the token can label[/]")
    shown = f"[{host}]" if ":" in host else host  # an IPv6 address in a URL takes brackets
    url = f"http://{shown}:{port}/?token={session.token}" + (f"&rater={quote(rater)}" if rater else "")
    console.print(f"labelling {len(session.items)} rollouts of {session.title}: open {url}", highlight=False,
                  soft_wrap=True)
    console.print(f"labels: {session.store.path} (Ctrl-C stops; a restart resumes)", highlight=False, soft_wrap=True)
    uvicorn.run(create_app(session), host=host, port=port, log_level="warning")
    if folder is not None:  # the session's ratings, kept in the bank beside the versions
        from goalbank.labelling.compare import store_ratings

        result = store_ratings(open_bank(bank), folder)
        if result is None:
            console.print("no answers yet: no ratings stored")
        else:
            console.print(ratings_table(result))
            console.print(f"stored as ratings session {result['session']} of {target}")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command()(label)
