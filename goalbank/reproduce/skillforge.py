"""The paper's SkillForge table: the 17 tasks, GROOT and STEVE-1, prompt vs PGT, ID and OOD.

One cell per (policy, task): `tune` from the task's prompt with the policy's paper defaults,
then the final iteration's evaluation against the prompt's on the same seeds. The table has
the paper's layout (its tab:skillforge): for each split, per policy, the prompt's score, the
score after PGT and the relative improvement; here each score carries its 95% CI and each
difference its paired CI. Everything needs the Minecraft engine and the released weights,
so the driver checks every cell's preflight before it loads any weights, and fails at once.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from goalbank.errors import GoalbankError, MissingDependencyError, NoPreferenceSignalError

#: The paper's 17 SkillForge tasks in its table's row order (collect, craft, explore, survive,
#: tool, then obsidian, as docs/minecraft-tasks.md maps them; rows 3/4 and 6/7 are not settled by
#: the paper's icons); explore_climb is people-ranked and reported apart.
SKILLFORGE_TASKS = (
    "wood", "dirt", "seagrass", "wool", "stonecutter", "enchant", "ladder", "crafting_table",
    "explore_mine", "explore_chest", "hunt", "combat", "plant", "pumpkin", "bow", "flint", "obsidian",
)
POLICIES = ("groot", "steve1")
SPLITS = ("id", "ood")
LABELS = {"groot": "GROOT", "steve1": "STEVE"}


@dataclass
class SkillForgeCell:
    policy: str
    task: str
    metric: str
    scores: dict[str, dict[str, Any]] = field(default_factory=dict)  # split -> prompt / pgt / diff
    stopped: str = ""
    version: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"policy": self.policy, "task": self.task, "metric": self.metric, "scores": self.scores,
                "stopped": self.stopped, "version": self.version}


def preflight(policies: tuple[str, ...], tasks: tuple[str, ...]) -> list[str]:
    """Every reason a cell cannot run here, before any weights load (empty: all can run)."""
    from goalbank.registry import get_family
    from goalbank.tasks import load_task, with_family

    problems: list[str] = []
    for name in policies:
        family = get_family(name)
        for task in tasks:
            for p in family.problems(with_family(load_task(task), name)):
                line = f"{name}: {p}"
                if line not in problems:
                    problems.append(line)
    return problems


def relative_improvement(prompt: float, tuned: float) -> float | None:
    """The paper's Δ: (PGT − prompt) / prompt; undefined when the prompt scores 0."""
    return None if prompt == 0 else (tuned - prompt) / prompt


def cell_from_report(policy: str, task: str, metric: str, report: Any) -> SkillForgeCell:
    """Prompt vs the last iteration evaluated (the prompt itself when no iteration ran)."""
    from goalbank.stats import paired_diff_ci

    cell = SkillForgeCell(policy, task, metric, stopped=report.stopped)
    # the version names the goal the scores below are of: with no iteration run, both are the prompt's
    cell.version = report.final_version if report.evals else None
    for split in SPLITS:
        base = report.baseline.get(split)
        if base is None:
            continue
        final = report.evals[-1][split] if report.evals else base
        b = base.values[: len(final.values)]
        cell.scores[split] = {
            "prompt": base.estimate.to_dict(),
            "pgt": final.estimate.to_dict(),
            "diff": paired_diff_ci(final.values, b).to_dict(),
            "relative": relative_improvement(float(base.estimate.mean), float(final.estimate.mean)),
        }
    return cell


def prompt_only_report(run_dir: Path, why: str) -> SimpleNamespace:
    """A tune that stopped before any iteration: its prompt evaluation (kept in the run folder),
    with PGT equal to the prompt, as `goalbank tune` leaves the task."""
    from goalbank.evaluate import SplitResult
    from goalbank.run_folder import RunFolder

    records = RunFolder(run_dir).read("baseline.json") or {}
    if not records:
        raise GoalbankError(f"{run_dir}: the tune stopped before evaluating the prompt ({why})")
    baseline = {s: SplitResult.from_record(s, rec) for s, rec in records.items()}
    return SimpleNamespace(baseline=baseline, evals=[], iterations=[], stopped=why, final_version=None)


def run_skillforge(
    out: Path,
    bank_root: Path,
    adapters: dict[str, Any],
    tasks: tuple[str, ...] = SKILLFORGE_TASKS,
    overrides: dict[str, Any] | None = None,
    max_steps: int | None = None,
    log: Callable[[str], None] = print,
) -> list[SkillForgeCell]:
    """Tune and score every (policy, task) cell, the goals into one bank per policy under
    `bank_root` (a bank binds each task to one adapter); a finished cell is kept in
    `out/cells/` and not run again when the driver is restarted."""
    import dataclasses

    from goalbank.algorithm import tune
    from goalbank.bank.store import GoalBank
    from goalbank.config import TuneConfig
    from goalbank.tasks import load_task, with_family

    cells_dir = Path(out) / "cells"
    cells_dir.mkdir(parents=True, exist_ok=True)
    cells: list[SkillForgeCell] = []
    for policy, adapter in adapters.items():
        bank = GoalBank(Path(bank_root) / policy)
        for task in tasks:
            saved = cells_dir / f"{policy}-{task}.json"
            if saved.is_file():
                d = json.loads(saved.read_text())
                cells.append(SkillForgeCell(**d))
                continue
            spec = with_family(load_task(task), policy)  # the task spec, run by this policy
            if max_steps is not None:
                spec = dataclasses.replace(spec, max_steps=max_steps)
            cfg = TuneConfig.resolve(adapter, spec.tuning, overrides)
            log(f"{policy} {task}: tuning")
            run_dir = Path(out) / "runs" / policy / task
            try:
                report = tune(spec, adapter, bank, cfg, run_dir=run_dir, log=lambda *a: None)
            except NoPreferenceSignalError as e:  # every rollout scored the same: the prompt stands
                report = prompt_only_report(run_dir, f"no preference signal: {e.message}")
            cell = cell_from_report(policy, task, spec.metric, report)
            tmp = saved.with_suffix(".tmp")
            tmp.write_text(json.dumps(cell.to_dict(), indent=1))
            tmp.replace(saved)
            cells.append(cell)
    return cells


def _fmt(metric: str, x: float) -> str:
    """Success as a percentage without the % sign, rewards to one decimal (the paper's format)."""
    return f"{100 * x:.1f}" if metric == "success" else f"{x:.1f}"


def skillforge_table(cells: list[SkillForgeCell], tasks: tuple[str, ...] = SKILLFORGE_TASKS) -> str:
    """Markdown in the paper's layout: per split, per policy, prompt | PGT | Δ (relative)."""
    by = {(c.policy, c.task): c for c in cells}
    policies = [p for p in POLICIES if any(c.policy == p for c in cells)]
    head = ["Task"]
    for split in SPLITS:
        for p in policies:
            head += [f"{split.upper()} {LABELS[p]}", f"{split.upper()} {LABELS[p]}+", f"{split.upper()} Δ"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for task in tasks:
        row = [task]
        for split in SPLITS:
            for p in policies:
                c = by.get((p, task))
                s = c.scores.get(split) if c else None
                if s is None:
                    row += ["-", "-", "-"]
                    continue
                pr, pg, rel = s["prompt"], s["pgt"], s["relative"]
                row += [
                    f"{_fmt(c.metric, pr['mean'])} [{_fmt(c.metric, pr['lo'])}, {_fmt(c.metric, pr['hi'])}]",
                    f"{_fmt(c.metric, pg['mean'])} [{_fmt(c.metric, pg['lo'])}, {_fmt(c.metric, pg['hi'])}]",
                    "n/a" if rel is None else f"{100 * rel:+.1f}%",
                ]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def write_results(out: Path, cells: list[SkillForgeCell], meta: dict[str, Any]) -> tuple[Path, Path]:
    out = Path(out)
    js, md = out / "skillforge.json", out / "skillforge.md"
    js.write_text(json.dumps({"meta": meta, "cells": [c.to_dict() for c in cells]}, indent=1))
    md.write_text(
        "# SkillForge: prompt vs PGT (95% CIs; Δ relative to the prompt)\n\n" + skillforge_table(cells)
    )
    return js, md


def require_ready(policies: tuple[str, ...], tasks: tuple[str, ...]) -> None:
    problems = preflight(policies, tasks)
    if problems:
        raise MissingDependencyError(
            "the SkillForge table cannot run here: " + "; ".join(problems),
            hint="it needs the Minecraft engine, JDK 8, a virtual display and the GROOT/STEVE-1 weights "
            "(README: Minecraft); `goalbank tasks` shows what each task lacks",
        )
    unknown = sorted(set(tasks) - set(SKILLFORGE_TASKS))
    if unknown:
        raise GoalbankError(f"not a SkillForge task: {unknown[0]}", hint=f"tasks: {', '.join(SKILLFORGE_TASKS)}")
