"""Progress off a terminal: plain lines, periodic for long phases, one final line for each."""

from __future__ import annotations

import io

from rich.console import Console

from goalbank.progress import PlainProgress, bar, make_progress


def test_plain_progress_prints_periodic_and_final_lines() -> None:
    out = io.StringIO()
    progress = PlainProgress(Console(file=out, width=80), interval=0.0)  # every update is due
    clock = iter(range(100))
    progress.get_time = lambda: float(next(clock))  # type: ignore[method-assign]
    with progress, bar(progress, "collect iteration 1", 4) as advance:
        for _ in range(3):
            advance(1, note="12 winners")
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("collect iteration 1: 1/4 (25%)") and lines[0].endswith("- 12 winners")
    assert "/s" in lines[1] and "eta" in lines[1]  # a rate and an eta once there are two samples
    assert lines[-1].startswith("collect iteration 1: 4/4 (100%)") and "eta" not in lines[-1]
    assert len(lines) == 4  # three advances and the completion, nothing after it


def test_a_terminal_gets_bars_and_a_pipe_gets_lines() -> None:
    assert isinstance(make_progress(Console(file=io.StringIO())), PlainProgress)
    assert not isinstance(make_progress(Console(file=io.StringIO(), force_terminal=True)), PlainProgress)
    assert not isinstance(make_progress(Console(file=io.StringIO()), enabled=False), PlainProgress)
