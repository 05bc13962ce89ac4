"""A tuning run's report: every iteration against the prompt on paired seeds, and its figure."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from goalbank.evaluate import SplitResult
from goalbank.stats import paired_diff_ci, paired_test


@dataclass
class TuneReport:
    task: str
    adapter: str
    run_dir: str
    prompt_version: int | None = None
    baseline: dict[str, SplitResult] = field(default_factory=dict)
    iterations: list[dict[str, Any]] = field(default_factory=list)
    evals: list[dict[str, SplitResult]] = field(default_factory=list)
    preflight: dict[str, Any] = field(default_factory=dict)
    start: dict[str, Any] = field(default_factory=dict)  # the starting point chosen before iteration 1
    start_version: int | None = None  # the start's own version, when it is not the prompt
    start_eval: dict[str, SplitResult] = field(default_factory=dict)  # its held-out scores, when stored
    from_version: int | None = None  # the stored goal a `--from` run started from
    stopped: str = ""  # why the loop ended (budget, no significant gain, nothing to prefer, ...)
    tagged: str | None = None
    notes: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)  # wall time per phase (where a tune's time goes)
    budget: dict[str, Any] = field(default_factory=dict)  # the episode budget and its time at the prompt's rate

    def comparison(self, split: str) -> list[dict[str, Any]]:
        """Each iteration against the prompt on paired seeds: mean, CI, paired difference."""
        base = self.baseline[split]
        rows = [{"stage": "prompt", "estimate": base.estimate, "diff": None, "p": None}]
        for i, ev in enumerate(self.evals, start=1):
            r = ev[split]
            b = base.values[: len(r.values)]  # earlier iterations run on the first seeds only
            rows.append(
                {
                    "stage": f"iter {i}",
                    "estimate": r.estimate,
                    "diff": paired_diff_ci(r.values, b),
                    "p": paired_test(r.values, b),
                    "episodes": len(r.values),
                }
            )
        return rows

    def start_row(self, split: str) -> dict[str, Any] | None:
        """The stored starting point against the prompt on paired seeds (None: it was the prompt)."""
        if split not in self.start_eval:
            return None
        r, base = self.start_eval[split], self.baseline[split]
        b = base.values[: len(r.values)]
        return {"stage": "start", "estimate": r.estimate, "diff": paired_diff_ci(r.values, b),
                "p": paired_test(r.values, b), "episodes": len(r.values)}

    def table_rows(self, split: str) -> list[dict[str, Any]]:
        """What a person reads: `comparison` with the starting point's row after the prompt's
        when the run did not start from the prompt, and each iteration's gain over that start
        (`diff_vs_start`, paired on the seeds both were scored on): PGT's own share of the gain."""
        rows = self.comparison(split)
        start = self.start_row(split)
        if start is None:
            return rows
        s = self.start_eval[split].values
        for row, ev in zip(rows[1:], self.evals, strict=True):
            v = ev[split].values
            n = min(len(v), len(s))
            row["diff_vs_start"] = paired_diff_ci(v[:n], s[:n])
        return [rows[0], start, *rows[1:]]

    @property
    def final_version(self) -> int | None:
        """The newest goal this run stored beyond its prompt: its last accepted iteration, else its
        stored starting point (a run whose iterations all stayed unchanged still ends there); None
        when it stored neither, keeping the prompt's goal or the `--from` goal (`from_version`)."""
        stored = [it["version"] for it in self.iterations if it.get("version") is not None]
        return stored[-1] if stored else self.start_version

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "adapter": self.adapter,
            "run_dir": self.run_dir,
            "prompt_version": self.prompt_version,
            "preflight": self.preflight,
            "start": self.start,
            "start_version": self.start_version,
            "from_version": self.from_version,
            "final_version": self.final_version,
            "stopped": self.stopped,
            "tagged": self.tagged,
            "notes": self.notes,
            "seconds": self.seconds,
            "budget": self.budget,
            "iterations": self.iterations,
            "comparison": {
                s: [
                    {
                        "stage": r["stage"],
                        "estimate": r["estimate"].to_dict(),
                        "diff_vs_prompt": r["diff"].to_dict() if r["diff"] else None,
                        "p": r["p"],
                        **({"diff_vs_start": r["diff_vs_start"].to_dict()} if "diff_vs_start" in r else {}),
                    }
                    for r in self.table_rows(s)
                ]
                for s in self.baseline
            },
        }


def plot_iterations(report: TuneReport, path: Path) -> Path | None:
    """The paper's iteration figure for one task: score per iteration, id and ood, with CIs."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(5, 3.4))
    rows: list[dict[str, Any]] = []
    for split, color in zip(report.baseline, ("black", "saddlebrown", "tab:blue", "tab:green"), strict=False):
        rows = report.table_rows(split)
        xs = list(range(len(rows)))
        m = [r["estimate"].mean for r in rows]
        lo = [r["estimate"].mean - r["estimate"].lo for r in rows]
        hi = [r["estimate"].hi - r["estimate"].mean for r in rows]
        ax.errorbar(xs, m, yerr=[lo, hi], marker="o", capsize=3, color=color, label=split)
    ax.set_xticks(range(len(rows)), [r["stage"].replace("iter ", "it ") for r in rows])  # every split has these stages
    ax.set_title(f"PGT on {report.task}")
    ax.set_ylabel("score (95% CI)")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


__all__ = ["TuneReport", "plot_iterations"]
