"""Continual-learning runs: tune tasks in order, re-evaluate every task after every stage.

The result is the matrix R[i][j] = score on task j after stage i (Avalanche's accuracy
matrix; LIBERO's success matrix), with 95% CIs from the per-episode results on paired seeds.
Entries with j > i are zero-shot scores (the task's prompt goal, not yet tuned).

* forgetting_j = R[j][j] - R[T][j]: the score just after task j was learned minus the final one
  (Avalanche); reported for every task but the last, with a paired-seed CI;
* BWT = mean_j<T (R[T][j] - R[j][j]) = -mean forgetting;
* average final score = mean_j R[T][j].

With a frozen policy and one goal per task, forgetting is zero by construction. The
re-evaluation is what proves it (and would catch a corrupted goal or a swapped policy).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalbank.stats import Estimate, mean_ci, paired_diff_ci


@dataclass
class CLMatrix:
    """Scores after each stage (rows) on each task (columns), with per-episode values."""

    method: str
    tasks: list[str]
    values: list[list[np.ndarray]]  # [stage][task] per-episode results on the same seeds
    notes: list[str] = field(default_factory=list)

    @property
    def scores(self) -> list[list[Estimate]]:
        return [[mean_ci(v) for v in row] for row in self.values]

    def forgetting(self) -> dict[str, Estimate]:
        """R[j][j] - R[T][j] for every task learned before the last stage."""
        last = len(self.values) - 1
        return {
            t: paired_diff_ci(self.values[j][j], self.values[last][j])
            for j, t in enumerate(self.tasks[:last])
        }

    def bwt(self) -> Estimate | None:
        """Backward transfer: mean over earlier tasks of (final - just learned), normal-approx CI."""
        f = list(self.forgetting().values())
        if not f:
            return None
        mean = -float(np.mean([e.mean for e in f])) + 0.0  # no "-0.000"
        se = math.sqrt(sum(((e.hi - e.lo) / (2 * 1.959964)) ** 2 for e in f)) / len(f)
        if not math.isfinite(se):
            se = 0.0
        return Estimate(
            mean=mean,
            lo=mean - 1.959964 * se,
            hi=mean + 1.959964 * se,
            n=sum(e.n for e in f),
            method="normal",
        )

    def average_final(self) -> float:
        return float(np.mean([v.mean() for v in self.values[-1]]))

    def to_dict(self) -> dict[str, Any]:
        bwt = self.bwt()
        return {
            "method": self.method,
            "tasks": self.tasks,
            "matrix": [[e.to_dict() for e in row] for row in self.scores],
            "forgetting": {t: e.to_dict() for t, e in self.forgetting().items()},
            "bwt": bwt.to_dict() if bwt else None,
            "average_final": self.average_final(),
            "notes": self.notes,
            "convention": "matrix[i][j] = score on task j after stage i (Avalanche); forgetting = R[j][j] - R[T][j]",
        }


def plot_matrices(matrices: Sequence[CLMatrix], path: Path) -> Path | None:
    """Heat-maps side by side (one per method), each cell 'mean\\n[lo, hi]'."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, axes = plt.subplots(1, len(matrices), figsize=(4.2 * len(matrices) + 0.5, 3.9), squeeze=False)
    for ax, m in zip(axes[0], matrices, strict=True):
        scores = m.scores
        grid = np.array([[e.mean for e in row] for row in scores])
        ax.imshow(grid, vmin=0, vmax=max(1.0, float(grid.max())), cmap="viridis")
        for i, row in enumerate(scores):
            for j, e in enumerate(row):
                ax.text(
                    j,
                    i,
                    f"{e.mean:.2f}\n[{e.lo:.2f},{e.hi:.2f}]",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if e.mean < 0.6 else "black",
                )
        ax.set_xticks(range(len(m.tasks)), m.tasks, rotation=30, ha="right", fontsize=7)
        ax.set_yticks(range(len(scores)), [f"after {t}" for t in m.tasks[: len(scores)]], fontsize=7)
        bwt = m.bwt()
        ax.set_title(
            f"{m.method}\nBWT {bwt.mean:+.3f} [{bwt.lo:+.3f}, {bwt.hi:+.3f}]" if bwt else m.method, fontsize=9
        )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def evaluate_all_tasks(
    adapter: Any,
    specs: Sequence[Any],
    goals: dict[str, torch.Tensor],
    cfg: Any,
    split: str,
    episodes: int,
    progress: Any,
    label: str,
) -> list[np.ndarray]:
    """One matrix row: every task's per-episode results with its current goal."""
    from goalbank.evaluate import evaluate_goal

    return [
        evaluate_goal(adapter, s, goals[s.name], split, episodes, envs=cfg.envs, workers=cfg.workers,
                      pool=cfg.pool, progress=progress, label=f"{s.name} {label}").values
        for s in specs
    ]


def run_goalbank_sequence(
    specs: Sequence[Any],
    adapter: Any,
    bank: Any,
    cfg: Any,
    *,
    split: str = "id",
    episodes: int = 500,
    progress: Any = None,
    log: Callable[[str], None] | None = None,
    runs_root_dir: Any = None,
) -> CLMatrix:
    """Tune each task's goal in turn (PGT, frozen policy); after each stage re-evaluate all tasks."""
    from goalbank.algorithm import tune

    goals: dict[str, torch.Tensor] = {s.name: adapter.initial_goal(s.prompt) for s in specs}
    rows: list[list[np.ndarray]] = []
    notes: list[str] = []
    for spec in specs:
        report = tune(spec, adapter, bank, cfg, progress=progress, log=log, runs_root_dir=runs_root_dir)
        notes += [f"{spec.name}: {n}" for n in report.notes]
        if report.final_version is not None:  # an accepted iteration, or the stored starting point
            goals[spec.name] = bank.get(f"{spec.name}:v{report.final_version}").goal  # read back from the bank
        # re-evaluated, never copied: this is the proof of no forgetting
        rows.append(evaluate_all_tasks(adapter, specs, goals, cfg, split, episodes, progress, "goal"))
    return CLMatrix(
        method="goalbank (PGT, frozen policy)", tasks=[s.name for s in specs], values=rows, notes=notes
    )
