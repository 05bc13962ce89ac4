"""9. Sample efficiency and β: the gain after one iteration against rollouts per iteration, and
against DPO's β at the default rollouts.

Here each iteration collects exactly N rollouts (no extra blocks for rare winners), so the x axis
is the pool the pairs are drawn from: up to the task's S pairs (50) at every N, fewer where
failures are scarce (each winner meets distinct losers), and a small N repeats winners across
pairs where a large one draws distinct ones. The pairs each point used are in its row. Every
point is on the same eval seeds, so points are paired.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.runs import Runner, final_stage
from goalbank.reproduce.tables import diff, diff_text, score, table


def point(runner: Runner, cells: CellStore, task: str, seed: int, rollouts: int, beta: float | None) -> dict[str, Any]:
    over: dict[str, Any] = {"iterations": 1, "rollouts": rollouts, "min_winners": 0, "max_iteration_rollouts": rollouts}
    if beta is not None:
        over["beta"] = beta
    r = runner.goal_cell(cells, task, seed, **over)
    final, base = final_stage(r), r["stages"]["prompt"]
    return {"rollouts": rollouts, "beta": r["beta"], "prompt": base, "final": final, "pairs": (r.get("pairs") or [None])[0],
            "gain": {s: diff(final[s], base[s]) for s in final}}  # fmt: skip


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    c = runner.cfg
    rows = []
    for task in runner.ordered(c.compare_tasks[:2]):
        for seed in runner.ordered(c.seeds):
            rows.append({"task": task, "seed": seed,
                         "by_rollouts": [point(runner, cells, task, seed, n, None) for n in c.sample_rollouts],
                         "by_beta": [point(runner, cells, task, seed, max(c.sample_rollouts), b) for b in c.betas]})  # fmt: skip
    return {"rows": rows, "verdicts": []}  # a dependence to show, not a claim to score


def render(result: dict[str, Any]) -> list[str]:
    body = [[r["task"], r["seed"], f"N = {p['rollouts']}", p.get("pairs") or "-", f"β = {p['beta']:g}", s, score(p["prompt"][s]),
             score(p["final"][s]), diff_text(p["gain"][s])]
            for r in result["rows"] for p in (*r["by_rollouts"], *r["by_beta"]) for s in p["final"]]  # fmt: skip
    return ["N is the pool of rollouts the iteration's pairs are drawn from: up to the task's S pairs at every N, "
            "fewer where failures are scarce.", "", *table(["task", "seed", "rollouts", "pairs", "β", "split", "prompt",
                                                           "after 1 iteration", "gain [95% CI]"], body)]  # fmt: skip


def plot(result: dict[str, Any], path: Path) -> Path | None:
    from goalbank.reproduce.plots import pyplot, save

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for r in result["rows"]:
        for ax, key, x in ((axes[0], "by_rollouts", "rollouts"), (axes[1], "by_beta", "beta")):
            pts = r[key]
            g = [p["gain"]["id"] for p in pts]
            ax.errorbar([p[x] for p in pts], [d["mean"] for d in g],
                        yerr=[[max(0.0, d["mean"] - d["lo"]) for d in g], [max(0.0, d["hi"] - d["mean"]) for d in g]],
                        marker="o", capsize=2, label=f"{r['task']} s{r['seed']}")  # fmt: skip
    axes[0].set_xlabel("rollouts per iteration")
    axes[1].set_xlabel("β")
    axes[1].set_xscale("log")
    for ax in axes:
        ax.set_ylabel("id gain after 1 iteration")
        ax.axhline(0, color="black", lw=0.8)
        ax.legend(fontsize=6)
    return save(fig, path)


EXPERIMENT = Experiment(
    name="sample_efficiency", title="Sample efficiency and β",
    claim="(a dependence, not a claim)", run=run, render=render, plot=plot,
)  # fmt: skip
