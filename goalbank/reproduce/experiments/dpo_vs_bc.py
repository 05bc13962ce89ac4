"""2. DPO against BC on positives at equal data: the same iterations, rollouts and protocol.

Both tune the goal only. BC's pairs are every success of the iteration's rollouts (the paper's
"positive trajectories"), not only the S winners DPO pairs, so equal data never starves it; both
hold out the same share of their pairs (20%) for the held-out loss. Each
method's learning rate is chosen from the same grid by its final goal's success on fresh
validation seeds (never the eval seeds); the sweep is reported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.experiments.weights_baselines import goal_sweep, sweep_text
from goalbank.reproduce.plots import bar_panels, seed_split_panels
from goalbank.reproduce.runs import Runner, final_stage
from goalbank.reproduce.tables import diff, diff_text, score, table, verdict

LOSSES = ("dpo", "bc")
#: each method's pairs: DPO's S winners against losers (the default), BC every success (it ignores the losers)
PAIRS = {"dpo": {}, "bc": {"pair_mode": "all_successes"}}


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    rows, diffs = [], []
    for task in runner.ordered(runner.cfg.compare_tasks):
        for seed in runner.ordered(runner.cfg.seeds):
            by = {loss: goal_sweep(runner, cells, task, seed, loss, **PAIRS[loss]) for loss in LOSSES}
            dpo, bc = (final_stage(by[m]["chosen"]) for m in LOSSES)
            cell = {"task": task, "seed": seed, "prompt": by["dpo"]["chosen"]["stages"]["prompt"],
                    "dpo": dpo, "bc": bc, "sweep": {m: by[m]["sweep"] for m in LOSSES},
                    "lr": {m: by[m]["chosen"]["lr"] for m in LOSSES}}  # fmt: skip
            rows.append(cell)
            diffs += [diff(dpo[s], bc[s]) for s in dpo]
    return {"rows": rows, "verdicts": [verdict("DPO beats BC on positives at equal data", diffs).to_dict()]}


def render(result: dict[str, Any]) -> list[str]:
    body = []
    for r in result["rows"]:
        for split in r["dpo"]:
            body.append([r["task"], r["seed"], split, score(r["prompt"][split]),
                         f"{score(r['bc'][split])} (lr {r['lr']['bc']:g})", f"{score(r['dpo'][split])} (lr {r['lr']['dpo']:g})",
                         diff_text(diff(r["dpo"][split], r["bc"][split]))])  # fmt: skip
    lines = table(["task", "seed", "split", "prompt", "BC (chosen lr)", "DPO (chosen lr)", "DPO − BC [95% CI]"], body)
    lines += ["", "Learning-rate sweep (final success on the sweep's validation seeds):", ""]
    lines += table(["task", "seed", "method", "lr → sweep score"],
                   [[r["task"], r["seed"], m, sweep_text(r["sweep"][m])]
                    for r in result["rows"] for m in LOSSES])  # fmt: skip
    return lines


def plot(result: dict[str, Any], path: Path) -> Path | None:
    def methods(r: dict[str, Any], s: str) -> dict[str, list[float]]:
        return {"prompt": r["prompt"][s], "BC": r["bc"][s], "DPO": r["dpo"][s]}

    return bar_panels(seed_split_panels(result["rows"], "dpo", methods), path)


EXPERIMENT = Experiment(
    name="dpo_vs_bc", title="DPO against BC on positives, at equal data",
    claim="DPO beats BC", run=run, render=render, plot=plot,
)  # fmt: skip
