"""Progress for rollouts, tuning epochs and evaluation (one place, one look).

On a terminal: rich bars. Off one (CI logs, `nohup`, `tee`, a notebook's captured output) a
live display cannot redraw, so `PlainProgress` prints a plain line per task every
`interval` seconds and when it finishes: phase, done/total, rate, eta."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

from rich import get_console
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

#: Seconds between two plain progress lines of one task (off a terminal).
PLAIN_INTERVAL = 10.0


class PlainProgress(Progress):
    """A progress that prints lines instead of redrawing bars: for output that is not a terminal."""

    def __init__(self, console: Console | None = None, interval: float = PLAIN_INTERVAL) -> None:
        super().__init__(console=console, disable=True)  # no live display; tasks are still tracked
        self.interval = interval
        self.last_line: dict[Any, float] = {}
        self.reported: set[Any] = set()  # tasks whose final line is out

    def update(self, task_id: Any, **kwargs: Any) -> None:  # type: ignore[override]
        """Track as rich does; print when the task finishes, and every `interval` seconds before."""
        super().update(task_id, **kwargs)
        if task_id in self.reported:
            return
        with self._lock:  # the base class's task table: O(1), where `self.tasks` copies every task
            task = self._tasks[task_id]
        done = task.total is not None and task.completed >= task.total
        now = self.get_time()
        since = self.last_line.get(task_id, task.start_time if task.start_time is not None else now)
        if done or now - since >= self.interval:
            self.last_line[task_id] = now
            if done:
                self.reported.add(task_id)
            self.console.print(plain_line(task), highlight=False, markup=False, soft_wrap=True)


def plain_line(task: Any) -> str:
    """`collect: 600/900 (67%), 45.1/s, 13 s, eta 7 s - note`."""
    total = int(task.total) if task.total is not None else None
    done = int(task.completed)
    parts = [f"{done}/{total} ({100 * done / total:.0f}%)" if total else f"{done}"]
    if task.speed:
        parts.append(f"{task.speed:.1f}/s")
    parts.append(f"{task.elapsed or 0:.0f} s")
    if total and done < total and task.time_remaining is not None:
        parts.append(f"eta {task.time_remaining:.0f} s")
    note = task.fields.get("note") or ""
    return f"{task.description}: " + ", ".join(parts) + (f" - {note}" if note else "")


def make_progress(console: Console | None = None, *, enabled: bool = True) -> Progress:
    """Rich bars on a terminal, plain periodic lines elsewhere (`enabled=False`: nothing)."""
    console = console if console is not None else get_console()  # rich's default, as Progress uses
    if enabled and not console.is_terminal:
        return PlainProgress(console)
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[note]}"),
        console=console,
        disable=not enabled,
        transient=False,
    )


@contextlib.contextmanager
def bar(progress: Progress | None, description: str, total: int) -> Iterator[Callable[..., None]]:
    """Yield `advance(k=1, note=None)`; a no-op when there is no progress display."""
    if progress is None:
        yield lambda k=1, note=None: None
        return
    tid = progress.add_task(description, total=total, note="")

    def advance(k: int = 1, note: str | None = None) -> None:
        progress.update(tid, advance=k, **({"note": note} if note is not None else {}))

    yield advance  # a phase that raised is left where it stopped, not shown as complete
    progress.update(tid, completed=progress.tasks[[t.id for t in progress.tasks].index(tid)].total)
