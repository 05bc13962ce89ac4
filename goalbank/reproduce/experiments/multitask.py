"""5. Multi-task learning and an ensemble (the paper's MTL table), on 6 tasks.

* Pretrained: the frozen policy with each task's prompt;
* Ensemble: one fully fine-tuned policy per task, each used for its own task (single-task
  experts, the same runs as experiment 4 where the tasks overlap);
* MTL: one policy fully fine-tuned on every task's data at once (goalbank.baselines.multitask);
* PGT: one goal per task on the frozen policy.

Every method with the shared protocol and its learning rate from its grid (MTL's by the mean
validation success over the tasks). The paper's claim is closeness, so each verdict (one per
comparator and split) asks that PGT is never significantly below it.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from goalbank.baselines.multitask import multitask_iteration
from goalbank.errors import NoPreferenceSignalError
from goalbank.fileio import stable_digest
from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.experiments.weights_baselines import (
    method_choice,
    pgt_sweep,
    sweep_scores,
    sweep_text,
)
from goalbank.reproduce.plots import bar_panels, seed_split_panels
from goalbank.reproduce.progress import load_progress, progress_path, save_progress
from goalbank.reproduce.runs import Runner, best_of_sweep, final_stage, lr_sweep
from goalbank.reproduce.tables import diff, diff_text, score, table, verdict


def mtl_run(runner: Runner, seed: int, lr: float, saved: Path | None = None) -> dict[str, Any]:
    """One MTL run; with `saved`, it continues from the last iteration saved there and saves each
    iteration it finishes (an hour-long cell then loses at most one iteration to a stop)."""
    specs = [runner.spec(t) for t in runner.cfg.multitask_tasks]
    adapter = runner.adapter(specs[0])
    goals = {s.name: adapter.initial_goal(s.prompt).detach() for s in specs}
    cfgs = {s.name: runner.tune_config(s, seed) for s in specs}
    state = (load_progress(saved, adapter) if saved else None) or {
        "offsets": {s.name: 0 for s in specs}, "outcomes": [], "iterations": [], "seconds": 0.0}  # fmt: skip
    offsets, outcomes, iterations = state["offsets"], state["outcomes"], state["iterations"]
    t0 = time.perf_counter() - state["seconds"]  # a resumed run's time includes its earlier attempts
    for it in range(len(outcomes) + 1, runner.cfg.iterations + 1):  # one outcome per iteration done
        if outcomes and outcomes[-1].startswith("stopped"):
            break
        try:
            info = multitask_iteration(adapter, specs, goals, cfgs, lr, it, offsets, runner.progress)
        except NoPreferenceSignalError as e:
            outcomes.append(f"stopped: {e.message}")
        else:
            outcomes.append(info["outcome"])
            iterations.append(info)  # rollouts, pairs and the optimisation per iteration: the data MTL saw
        if saved:
            save_progress(saved, adapter, {**state, "seconds": time.perf_counter() - t0})
    final = {s.name: runner.evaluate(adapter, s, goals[s.name], f"MTL {s.name}") for s in specs}
    sweep = sum(runner.sweep_score(adapter, s, goals[s.name]) for s in specs) / len(specs)
    return {"lr": lr, "final": final, "outcomes": outcomes, "iterations": iterations, "sweep_score": sweep,
            "seconds": round(time.perf_counter() - t0, 1)}  # fmt: skip


def mtl_cell(runner: Runner, cells: CellStore, seed: int, lr: float) -> dict[str, Any]:
    # the key names the data rule, which changed (every task now holds out its pairs), and every task's
    # resolved tuning config: older cells never match
    tasks = runner.cfg.multitask_tasks
    configs = [runner.tune_config(runner.spec(t), seed).to_dict() for t in tasks]
    key = ("mtl", seed, lr, stable_digest([runner.tasks_digest(tasks), "each task holds out pairs", configs]))
    saved = progress_path(cells.path(*key))
    result = cells.get(key, lambda: mtl_run(runner, seed, lr, saved))
    saved.unlink(missing_ok=True)  # the cell is written: its progress is no longer needed
    return result


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    c = runner.cfg
    rows, mtl_sweeps = [], {}
    against: dict[tuple[str, str], list[dict[str, Any]]] = {}  # (comparator, split) -> paired differences
    for seed in runner.ordered(c.seeds):
        mtl_runs = lr_sweep(lambda lr, seed=seed: mtl_cell(runner, cells, seed, lr), c.weight_lrs, runner.reverse)
        mtl = best_of_sweep(mtl_runs)
        mtl_sweeps[str(seed)] = sweep_scores(mtl_runs)
        for task in runner.ordered(c.multitask_tasks):
            pgt_runs = pgt_sweep(runner, cells, task, seed)
            pgt = pgt_runs["chosen"]
            ens = method_choice(runner, cells, task, seed, "full", c.weight_lrs)
            final = final_stage(pgt)
            rows.append({"task": task, "seed": seed, "pretrained": pgt["stages"]["prompt"], "ensemble": ens["final"],
                         "ensemble_lr": ens["lr"], "mtl": mtl["final"][task], "mtl_lr": mtl["lr"], "pgt": final,
                         "pgt_lr": pgt["lr"], "sweeps": {"ensemble": ens["sweep"], "PGT": pgt_runs["sweep"]}})  # fmt: skip
            for s in final:
                against.setdefault(("MTL", s), []).append(diff(final[s], mtl["final"][task][s]))
                against.setdefault(("the ensemble", s), []).append(diff(final[s], ens["final"][s]))
    # one verdict per comparator and split: the paper finds PGT a little below MTL in distribution and
    # above it out of it, which one pooled verdict would blur (chosen before any multi-task run existed)
    return {"rows": rows, "mtl_sweeps": mtl_sweeps,
            "verdicts": [verdict(f"PGT is close to {who}, {split} (never significantly worse)", d, kind="matches").to_dict()
                         for (who, split), d in against.items()]}  # fmt: skip


METHODS = {"pretrained": "pretrained", "ensemble": "ensemble", "mtl": "MTL", "pgt": "PGT"}


def paper_table(rows: list[dict[str, Any]], seed: int) -> list[str]:
    """One seed in the paper's layout (a row per task, each split's four methods side by side), with
    an average row over the tasks' episodes, as the paper compares aggregates."""
    mine = [r for r in rows if r["seed"] == seed]
    splits = list(mine[0]["pgt"])
    body = [[r["task"], *(score(r[m][s]) for s in splits for m in METHODS)] for r in mine]
    pooled = {(m, s): np.concatenate([r[m][s] for r in mine]) for m in METHODS for s in splits}
    body.append(["average", *(score(pooled[m, s]) for s in splits for m in METHODS)])

    def gap(m: str) -> str:
        return ", ".join(f"{s} {diff_text(diff(pooled['pgt', s], pooled[m, s]))}" for s in splits)

    return [*table(["task", *(f"{s} {name}" for s in splits for name in METHODS.values())], body), "",
            f"Average, paired: PGT − MTL {gap('mtl')}; PGT − ensemble {gap('ensemble')}."]


def render(result: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    for seed in sorted({r["seed"] for r in result["rows"]}):
        lines += [f"Seed {seed}, the paper's MTL table (± is the 95% CI half-width; the average pools the tasks' "
                  "episodes):", "", *paper_table(result["rows"], seed), ""]
    lines += ["Every (task, seed, split), with each method's chosen rate and PGT's paired differences:", ""]
    body = [[r["task"], r["seed"], s, score(r["pretrained"][s]), f"{score(r['ensemble'][s])} (lr {r['ensemble_lr']:g})",
             f"{score(r['mtl'][s])} (lr {r['mtl_lr']:g})", score(r["pgt"][s]), diff_text(diff(r["pgt"][s], r["mtl"][s])),
             diff_text(diff(r["pgt"][s], r["ensemble"][s]))]
            for r in result["rows"] for s in r["pgt"]]  # fmt: skip
    lines += table(["task", "seed", "split", "pretrained", "ensemble", "MTL", "PGT", "PGT − MTL", "PGT − ensemble"], body)
    lines += ["", "Learning-rate sweeps (final success on the sweep's validation seeds; a grid is extended past an edge",
              "its sweep chooses). MTL trains one policy, so it has one rate for every task, chosen by the mean over",
              "them; PGT and the ensemble choose a rate per task.", ""]
    sweeps = [["every task", seed, "MTL", sweep_text(s)] for seed, s in result.get("mtl_sweeps", {}).items()]
    sweeps += [[r["task"], r["seed"], k, sweep_text(s)] for r in result["rows"] for k, s in r.get("sweeps", {}).items()]
    return lines + table(["task", "seed", "method", "lr → sweep score"], sweeps)


def plot(result: dict[str, Any], path: Path) -> Path | None:
    def methods(r: dict[str, Any], s: str) -> dict[str, list[float]]:
        return {name: r[m][s] for m, name in METHODS.items()}

    return bar_panels(seed_split_panels(result["rows"], "pgt", methods), path)


EXPERIMENT = Experiment(
    name="multitask", title="Multi-task learning and an ensemble",
    claim="PGT is close to multi-task learning and an ensemble", run=run, render=render, plot=plot,
)  # fmt: skip
