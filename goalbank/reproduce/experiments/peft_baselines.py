"""7. PGT against LoRA, BitFit and VeRA on the frozen policy (goalbank.baselines.peft_weights).

The same preference data protocol and loss (DPO); each method's learning rate from the same
grid rule. The trainable-parameter count of each is reported beside its score.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from goalbank.baselines.peft_weights import PEFT_METHODS
from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.experiments.weights_baselines import method_choice, pgt_choice
from goalbank.reproduce.plots import bars
from goalbank.reproduce.runs import Runner, final_stage
from goalbank.reproduce.tables import diff, diff_text, score, table, verdict


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    rows, against = [], []
    for task in runner.cfg.compare_tasks:
        for seed in runner.cfg.seeds:
            pgt = pgt_choice(runner, cells, task, seed)
            methods = {m: method_choice(runner, cells, task, seed, m, runner.cfg.peft_lrs) for m in PEFT_METHODS}
            final = final_stage(pgt)
            rows.append({"task": task, "seed": seed, "prompt": pgt["stages"]["prompt"], "pgt": final,
                         "pgt_lr": pgt["lr"], "pgt_parameters": pgt["trainable_parameters"], "methods": methods})  # fmt: skip
            against += [diff(final[s], m["final"][s]) for m in methods.values() for s in final]
    return {"rows": rows, "verdicts": [verdict("PGT is competitive with LoRA, BitFit and VeRA (never significantly "
                                               "worse)", against, kind="matches").to_dict()]}  # fmt: skip


def render(result: dict[str, Any]) -> list[str]:
    body = []
    for r in result["rows"]:
        for split in r["pgt"]:
            body.append([r["task"], r["seed"], split, score(r["prompt"][split]),
                         *[f"{score(m['final'][split])} (lr {m['lr']:g})" for m in r["methods"].values()],
                         score(r["pgt"][split]),
                         *[diff_text(diff(r["pgt"][split], m["final"][split])) for m in r["methods"].values()]])  # fmt: skip
    names = [m.replace("lora", "LoRA").replace("bitfit", "BitFit").replace("vera", "VeRA") for m in PEFT_METHODS]
    lines = table(["task", "seed", "split", "prompt", *names, "PGT", *[f"PGT − {n}" for n in names]], body)
    if result["rows"]:
        r = result["rows"][0]
        lines += ["", "Trainable parameters: " + ", ".join(
            [f"{n} {m['parameters']:,}" for n, m in zip(names, r["methods"].values(), strict=True)]
            + [f"PGT {r['pgt_parameters']:,}"]) + "."]  # fmt: skip
    return lines


def plot(result: dict[str, Any], path: Path) -> Path | None:
    groups = {f"{r['task']} s{r['seed']} {s}": {**{k: m["final"][s] for k, m in r["methods"].items()}, "PGT": r["pgt"][s]}
              for r in result["rows"] for s in r["pgt"]}  # fmt: skip
    return bars(groups, path)


EXPERIMENT = Experiment(
    name="peft_baselines", title="PGT against LoRA, BitFit and VeRA",
    claim="PGT is competitive with LoRA, BitFit and VeRA", run=run, render=render, plot=plot,
)  # fmt: skip
