"""Markdown cells and verdicts from stored per-episode results (paired 95% CIs)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from goalbank.stats import mean_ci, paired_diff_ci, paired_test, relative_improvement


def arr(values: Sequence[float]) -> np.ndarray:
    return np.asarray(values, dtype=float)


def in_order(by_key: dict[str, Any], keys: Iterable[str]) -> list[tuple[str, Any]]:
    """`by_key`'s items in the order of `keys` (those it has): a result read back from JSON has its
    keys sorted, so a table must never follow a dict's own order."""
    return [(k, by_key[k]) for k in keys if k in by_key]


def score(values: Sequence[float]) -> str:
    """'0.955 ±0.013' (mean and 95% CI half-width)."""
    e = mean_ci(arr(values))
    return f"{e.mean:.3f} ±{(e.hi - e.lo) / 2:.3f}"


def diff(a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    """mean(a - b) on paired episodes, its 95% CI and p-value."""
    e = paired_diff_ci(arr(a), arr(b))
    return {"mean": e.mean, "lo": e.lo, "hi": e.hi, "p": paired_test(arr(a), arr(b)), "n": len(a)}


def diff_text(d: dict[str, Any]) -> str:
    """Three decimals, more where a significant CI's bound would print as 0 and read as noise."""
    edge = d["lo"] if d["lo"] > 0 else d["hi"] if d["hi"] < 0 else None
    digits = 3
    while edge is not None and round(abs(edge), digits) == 0 and digits < 6:
        digits += 1
    return f"{d['mean']:+.{digits}f} [{d['lo']:+.{digits}f}, {d['hi']:+.{digits}f}]"


def relative(before: Sequence[float], after: Sequence[float]) -> str:
    """The paper's Δ: (after - before) / before, as a percentage ('-' when before is 0)."""
    r = relative_improvement(float(np.mean(before)), float(np.mean(after)))
    return "-" if r is None else f"{100 * r:+.1f}%"


def sign(d: dict[str, Any]) -> int:
    """+1 significantly above, -1 significantly below, 0 within noise (95% CI)."""
    return 1 if d["lo"] > 0 else -1 if d["hi"] < 0 else 0


@dataclass(frozen=True)
class Verdict:
    """A paper claim against the cells that test it: reproduced, not reproduced, or mixed."""

    claim: str
    wins: int
    ties: int
    losses: int
    kind: str = "beats"  # "beats": significantly better; "matches": never significantly worse
    pooled: dict[str, float] | None = None  # the mean of the cells' differences, with a 95% CI

    @property
    def label(self) -> str:
        n = self.wins + self.ties + self.losses
        if self.kind == "matches":
            return "reproduced" if not self.losses else "not reproduced" if 2 * self.losses >= n else "mixed"
        if not self.wins:
            return "not reproduced"
        return "reproduced" if not self.losses and self.wins >= self.ties else "mixed"

    def text(self) -> str:
        n = self.wins + self.ties + self.losses
        return (f"**{self.label}**: {self.claim} — significantly better in {self.wins} of {n} cells, "
                f"within noise in {self.ties}, significantly worse in {self.losses} (paired 95% CIs)")  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        return {"claim": self.claim, "label": self.label, "kind": self.kind, "wins": self.wins, "ties": self.ties,
                "losses": self.losses, "pooled": self.pooled}  # fmt: skip


def pooled(diffs: Sequence[dict[str, Any]]) -> dict[str, float] | None:
    """The mean of the cells' paired differences, its CI from theirs as if the cells were
    independent: one number beside the per-cell count, which with many cells finds a "worse"
    cell by chance (36 two-sided tests at 5% do so more often than not) and which, with
    underpowered cells, calls a real gap "within noise"."""
    if not diffs:
        return None
    k = len(diffs)
    mean = sum(d["mean"] for d in diffs) / k
    se = sum(((d["hi"] - d["lo"]) / 3.92) ** 2 for d in diffs) ** 0.5 / k
    return {"mean": mean, "lo": mean - 1.96 * se, "hi": mean + 1.96 * se, "cells": k}


def verdict(claim: str, diffs: Sequence[dict[str, Any]], kind: str = "beats") -> Verdict:
    signs = [sign(d) for d in diffs]
    return Verdict(claim, signs.count(1), signs.count(0), signs.count(-1), kind, pooled(diffs))


def table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return out


__all__ = ["Verdict", "arr", "diff", "diff_text", "in_order", "pooled", "relative", "score", "sign", "table", "verdict"]
