"""The report's figures (matplotlib, Agg): iteration curves and grouped bars with 95% CIs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from goalbank.reproduce.tables import arr
from goalbank.stats import mean_ci


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path) -> Path:
    """Lay out, write and close a figure."""
    plt = pyplot()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: panels per row of a figure
PANELS_PER_ROW = 4


def _err(values: Sequence[Sequence[float]]) -> tuple[list[float], list[list[float]]]:
    ests = [mean_ci(arr(v)) for v in values]
    return [e.mean for e in ests], [[max(0.0, e.mean - e.lo) for e in ests], [max(0.0, e.hi - e.mean) for e in ests]]


def curves(panels: dict[str, dict[str, list[Sequence[float]]]], lines: dict[str, dict[str, float]],
           xlabels: Sequence[str], path: Path, ylabel: str = "success") -> Path:
    """One panel per key, at most `PANELS_PER_ROW` to a row (a row of 12 is unreadable); each
    curve a list of per-episode arrays (one per x); dotted lines."""
    plt = pyplot()
    cols = min(PANELS_PER_ROW, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax, (title, series) in zip(axes.flat, panels.items(), strict=False):
        for name, points in series.items():
            m, e = _err(points)
            ax.errorbar(range(len(m)), m, yerr=e, marker="o", capsize=2, label=name)
        for name, y in lines.get(title, {}).items():
            ax.axhline(y, ls=":", color="black", lw=1, label=name)
        ax.set_xticks(range(len(xlabels)), xlabels, fontsize=7)
        ax.set_title(title, fontsize=9)
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=6)
    return save(fig, path)


def _draw_bars(ax, groups: dict[str, dict[str, Sequence[float]]], ylabel: str) -> None:
    methods = list(dict.fromkeys(m for g in groups.values() for m in g))
    width = 0.8 / max(1, len(methods))
    for i, method in enumerate(methods):
        keys = [k for k in groups if method in groups[k]]
        m, e = _err([groups[k][method] for k in keys])
        xs = [list(groups).index(k) + i * width for k in keys]
        ax.bar(xs, m, width, yerr=e, capsize=2, label=method)
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(groups))], list(groups), rotation=30, ha="right", fontsize=7)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1.05)


def bar_panels(panels: dict[str, dict[str, dict[str, Sequence[float]]]], path: Path, ylabel: str = "success") -> Path:
    """One panel of grouped bars per key (a seed and split), two to a row where they are narrow: a
    single row of every group is too wide to read once tasks × seeds × splits pass a dozen."""
    plt = pyplot()
    width = max(len(groups) * len({m for g in groups.values() for m in g}) for groups in panels.values())
    cols = 2 if width <= 16 and len(panels) > 1 else 1
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(cols * max(4.0, 0.55 * width), 3.0 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, (label, groups) in zip(axes.flat, panels.items(), strict=False):
        _draw_bars(ax, groups, ylabel)
        ax.set_title(label, fontsize=8)
    axes[0, -1].legend(*axes[0, 0].get_legend_handles_labels(), fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return save(fig, path)


def seed_split_panels(rows: Sequence[dict], split_key: str,
                      methods: Callable[[dict, str], dict[str, Sequence[float]]]) -> dict[str, dict[str, dict]]:
    """`bar_panels`' input from an experiment's rows: a panel per seed and split (the splits of
    `row[split_key]`), a group per task, `methods(row, split)` its bars."""
    panels: dict[str, dict[str, dict]] = {}
    for r in rows:
        for split in r[split_key]:
            panels.setdefault(f"seed {r['seed']}, {split}", {})[r["task"]] = methods(r, split)
    return panels


def heatmaps(rows: dict[str, dict[str, dict]], path: Path) -> Path:
    """Continual-learning matrices (CLMatrix.to_dict form), one row of methods per `rows` key (a
    seed and split): mean and 95% CI per cell, so every seed is seen, not only the first."""
    import numpy as np

    plt = pyplot()
    width = max(len(methods) for methods in rows.values())
    fig, axes = plt.subplots(len(rows), width, figsize=(3.6 * width, 3.6 * len(rows)), squeeze=False)
    for line, (label, methods) in zip(axes, rows.items(), strict=True):
        for ax in line[len(methods):]:
            ax.axis("off")
        for ax, (name, s) in zip(line, methods.items(), strict=False):
            grid = np.array([[e["mean"] for e in row] for row in s["matrix"]])
            ax.imshow(grid, vmin=0, vmax=1, cmap="viridis")
            for i, row in enumerate(s["matrix"]):
                for j, e in enumerate(row):
                    ax.text(j, i, f"{e['mean']:.2f}\n[{e['lo']:.2f},{e['hi']:.2f}]", ha="center", va="center",
                            fontsize=6, color="white" if e["mean"] < 0.6 else "black")  # fmt: skip
            ax.set_xticks(range(len(s["tasks"])), s["tasks"], rotation=30, ha="right", fontsize=6)
            ax.set_yticks(range(len(s["matrix"])), [f"after {t}" for t in s["tasks"][: len(s["matrix"])]], fontsize=6)
            bwt = s.get("bwt")
            ax.set_title(f"{label}: {name}" + (f"\nBWT {bwt['mean']:+.3f}" if bwt else ""), fontsize=8)
    return save(fig, path)


__all__ = ["bar_panels", "curves", "heatmaps", "pyplot", "save", "seed_split_panels"]
