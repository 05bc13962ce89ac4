"""4. PGT against full fine-tuning, in and out of distribution.

Both train on in-distribution rollouts with the shared protocol; full fine-tuning trains every
policy weight with the goal fixed at the prompt's. The paper reports PGT +13.4% over it ood.
Because fine-tuning's result depends on its learning rate, every grid point is shown.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.experiments.weights_baselines import by_rate, method_choice, pgt_sweep
from goalbank.reproduce.plots import bar_panels, seed_split_panels
from goalbank.reproduce.runs import Runner, final_stage
from goalbank.reproduce.tables import diff, diff_text, relative, score, table, verdict


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    rows, ood = [], []
    for task in runner.ordered(runner.cfg.compare_tasks):
        for seed in runner.ordered(runner.cfg.seeds):
            pgt = pgt_sweep(runner, cells, task, seed)["chosen"]
            ft = method_choice(runner, cells, task, seed, "full", runner.cfg.weight_lrs)
            rows.append({"task": task, "seed": seed, "prompt": pgt["stages"]["prompt"], "pgt": final_stage(pgt),
                         "pgt_lr": pgt["lr"], "ft": ft})  # fmt: skip
            if "ood" in ft["final"]:
                ood.append(diff(final_stage(pgt)["ood"], ft["final"]["ood"]))
    return {"rows": rows, "verdicts": [verdict("PGT beats full fine-tuning out of distribution", ood).to_dict()]}


def render(result: dict[str, Any]) -> list[str]:
    body, sweep = [], []
    for r in result["rows"]:
        for split in r["pgt"]:
            ft = r["ft"]["final"][split]
            body.append([r["task"], r["seed"], split, score(r["prompt"][split]),
                         f"{score(ft)} (lr {r['ft']['lr']:g})", f"{score(r['pgt'][split])} (lr {r['pgt_lr']:g})",
                         diff_text(diff(r["pgt"][split], ft)), relative(ft, r["pgt"][split])])  # fmt: skip
            sweep.append([r["task"], r["seed"], split,
                          ", ".join(f"{lr:g}: {score(v[split])}" for lr, v in by_rate(r["ft"]["by_lr"]))])  # fmt: skip
    lines = table(["task", "seed", "split", "prompt", "full fine-tuning", "PGT", "PGT − FT [95% CI]",
                   "PGT vs FT (relative)"], body)  # fmt: skip
    lines += ["", "Full fine-tuning at every learning rate of its grid (eval seeds, for the dependence only;",
              "the choice above was made on validation seeds):", ""]
    return lines + table(["task", "seed", "split", "lr: success"], sweep)


def plot(result: dict[str, Any], path: Path) -> Path | None:
    def methods(r: dict[str, Any], s: str) -> dict[str, list[float]]:
        return {"prompt": r["prompt"][s], "full FT": r["ft"]["final"][s], "PGT": r["pgt"][s]}

    return bar_panels(seed_split_panels(result["rows"], "pgt", methods), path)


EXPERIMENT = Experiment(
    name="finetune_ood", title="PGT against full fine-tuning, in and out of distribution",
    claim="PGT beats full fine-tuning out of distribution", run=run, render=render, plot=plot,
)  # fmt: skip
