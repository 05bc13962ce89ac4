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
from goalbank.reproduce.experiments.weights_baselines import method_choice, pgt_sweep, sweep_text
from goalbank.reproduce.plots import bar_panels, seed_split_panels
from goalbank.reproduce.runs import Runner, final_stage
from goalbank.reproduce.tables import diff, diff_text, score, table, verdict

NAMES = {"lora": "LoRA", "bitfit": "BitFit", "vera": "VeRA"}


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    rows: list[dict[str, Any]] = []
    against: dict[str, list[dict[str, Any]]] = {m: [] for m in PEFT_METHODS}  # per method: paired differences
    for task in runner.ordered(runner.cfg.compare_tasks):
        for seed in runner.ordered(runner.cfg.seeds):
            pgt_runs = pgt_sweep(runner, cells, task, seed)
            pgt = pgt_runs["chosen"]
            methods = {m: method_choice(runner, cells, task, seed, m, runner.cfg.peft_lrs) for m in PEFT_METHODS}
            final = final_stage(pgt)
            rows.append({"task": task, "seed": seed, "prompt": pgt["stages"]["prompt"], "pgt": final,
                         "pgt_lr": pgt["lr"], "pgt_parameters": pgt["trainable_parameters"], "pgt_sweep": pgt_runs["sweep"],
                         "methods": methods})  # fmt: skip
            for m, r in methods.items():
                against[m] += [diff(final[s], r["final"][s]) for s in final]
    # one verdict per method (chosen before any PEFT run existed): a pooled one would hide which method PGT trails
    return {"rows": rows, "verdicts": [verdict(f"PGT is competitive with {NAMES[m]} (never significantly worse)", d,
                                               kind="matches").to_dict() for m, d in against.items()]}  # fmt: skip


def _methods(row: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """A row's methods by name, in PEFT_METHODS' order: a result read back from JSON has its keys
    sorted, so the columns must never follow the dict's own order."""
    return [(NAMES[m], row["methods"][m]) for m in PEFT_METHODS]


def render(result: dict[str, Any]) -> list[str]:
    body = []
    for r in result["rows"]:
        for split in r["pgt"]:
            body.append([r["task"], r["seed"], split, score(r["prompt"][split]),
                         *[f"{score(m['final'][split])} (lr {m['lr']:g})" for _, m in _methods(r)],
                         score(r["pgt"][split]),
                         *[diff_text(diff(r["pgt"][split], m["final"][split])) for _, m in _methods(r)]])  # fmt: skip
    names = [NAMES[m] for m in PEFT_METHODS]
    lines = table(["task", "seed", "split", "prompt", *names, "PGT", *[f"PGT − {n}" for n in names]], body)
    if result["rows"]:
        r = result["rows"][0]
        lines += ["", "Trainable parameters: " + ", ".join(
            [f"{n} {m['parameters']:,}" for n, m in _methods(r)] + [f"PGT {r['pgt_parameters']:,}"]) + "."]  # fmt: skip
    lines += ["", "Learning-rate sweeps (final success on the sweep's validation seeds; a grid is extended past an",
              "edge its sweep chooses):", ""]
    lines += table(["task", "seed", "method", "lr → sweep score"],
                   [[r["task"], r["seed"], n, sweep_text(m["sweep"])] for r in result["rows"] for n, m in _methods(r)]
                   + [[r["task"], r["seed"], "PGT", sweep_text(r.get("pgt_sweep", {}))] for r in result["rows"]])  # fmt: skip
    return lines


def plot(result: dict[str, Any], path: Path) -> Path | None:
    def methods(r: dict[str, Any], s: str) -> dict[str, list[float]]:
        return {**{n: m["final"][s] for n, m in _methods(r)}, "PGT": r["pgt"][s]}

    return bar_panels(seed_split_panels(result["rows"], "pgt", methods), path)


EXPERIMENT = Experiment(
    name="peft_baselines", title="PGT against LoRA, BitFit and VeRA",
    claim="PGT is competitive with LoRA, BitFit and VeRA", run=run, render=render, plot=plot,
)  # fmt: skip
