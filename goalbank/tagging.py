"""Moving an alias after tuning: only to a goal that beats the prompt on paired held-out seeds."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from goalbank.report import TuneReport


def tag_if_better(bank: Any, task: str, report: TuneReport, alias: str, log: Callable[[str], None]) -> str | None:
    """Move `alias` to the run's final goal only if it beats the prompt on paired id seeds."""
    rows = report.comparison("id")[1:]
    stored = [i for i in range(len(rows)) if report.iterations[i].get("version") is not None]
    if not stored and (report.start_version is None or not rows):
        msg = f"not tagging @{alias}: no iteration produced an accepted goal"
        report.notes.append(msg)
        log(f"[yellow]{msg}[/]")
        return None
    # the run's final goal, chosen on validation seeds; never the best-looking one on eval seeds.
    # With no accepted iteration it is the stored starting point, whose scores every row carries.
    best = stored[-1] if stored else len(rows) - 1
    diff, p = rows[best]["diff"], rows[best]["p"]
    version = report.final_version
    if diff.lo > 0 and p < 0.05:
        if bank.aliases(task).get(alias) == version:
            log(f"{task}@{alias} already points to v{version}")
            return f"{task}:v{version}"
        bank.tag(
            f"{task}:v{version}",
            alias,
            reason=f"{f'pgt iter {best + 1}' if stored else 'starting point'}: +{diff.mean:.3f} [{diff.lo:.3f}, {diff.hi:.3f}] vs prompt (p={p:.2g})",
        )
        log(f"tagged {task}:v{version} as @{alias}")
        return f"{task}:v{version}"
    msg = (
        f"not tagging @{alias}: the final goal ({f'iteration {best + 1}' if stored else 'the starting point'}) "
        "is not significantly better than the prompt "
        f"(diff {diff.mean:+.3f} [{diff.lo:.3f}, {diff.hi:.3f}], p={p:.2g})"
    )
    report.notes.append(msg)
    log(f"[yellow]{msg}[/]")
    return None


__all__ = ["tag_if_better"]
