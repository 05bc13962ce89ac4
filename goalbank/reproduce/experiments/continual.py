"""6. Continual learning in a fixed task order: PGT against NCL, EWC, ER and KD (each on full
fine-tuning, as in the paper). The [after stage i, task j] matrix, forgetting, BWT and the final
average, each with a 95% CI, in and out of distribution.

Every method's stages use the shared protocol. NCL's learning rate and each regulariser's
strength λ (at NCL's learning rate) are chosen by the mean final success over the tasks on fresh
validation seeds; PGT's learning rate the same way. Every grid point's outcome is reported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from goalbank.baselines.continual_regularizers import CL_METHODS
from goalbank.continual import CLMatrix
from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.continual_runs import pgt_cell, weights_cell
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.plots import heatmaps
from goalbank.reproduce.runs import Runner, best_of_sweep, lr_sweep
from goalbank.reproduce.tables import diff, diff_text, in_order, table, verdict
from goalbank.stats import mean_ci

NAMES = {"pgt": "PGT (goalbank)", "ncl": "NCL", "ewc": "EWC", "er": "ER", "kd": "KD"}


def matrix(run: dict[str, Any], split: str) -> CLMatrix:
    return CLMatrix(NAMES[run["method"]], run["tasks"], [[np.asarray(v) for v in row] for row in run["matrix"][split]])


def summary(run: dict[str, Any], split: str) -> dict[str, Any]:
    m = matrix(run, split)
    final = np.concatenate(m.values[-1])
    return {**m.to_dict(), "average_final_ci": mean_ci(final).to_dict()}


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    c = runner.cfg
    rows = []
    for seed in c.seeds:
        pgt_runs = lr_sweep(lambda lr, seed=seed: pgt_cell(runner, cells, seed, lr), c.goal_lrs)
        ncl_runs = lr_sweep(lambda lr, seed=seed: weights_cell(runner, cells, seed, "ncl", lr, 0.0), c.weight_lrs)
        ncl = best_of_sweep(ncl_runs)
        chosen = {"pgt": best_of_sweep(pgt_runs), "ncl": ncl}
        sweeps = {"pgt": [[r["lr"], r["sweep_score"]] for r in pgt_runs], "ncl": [[r["lr"], r["sweep_score"]] for r in ncl_runs]}
        for method in CL_METHODS[1:]:
            runs = [weights_cell(runner, cells, seed, method, ncl["lr"], s) for s in c.cl_strengths]
            chosen[method], sweeps[method] = best_of_sweep(runs), [[r["strength"], r["sweep_score"]] for r in runs]
        splits = list(chosen["pgt"]["matrix"])
        rows.append({"seed": seed, "sweeps": sweeps, "chosen": {k: {"lr": v["lr"], "strength": v.get("strength")}
                                                                for k, v in chosen.items()},
                     "summary": {k: {sp: summary(v, sp) for sp in splits} for k, v in chosen.items()},
                     "against_pgt": {m: {sp: against_pgt(chosen, m, sp) for sp in splits} for m in CL_METHODS}})  # fmt: skip
    return {"rows": rows, "verdicts": [verdict(f"PGT forgets less than {NAMES[m]}", less_forgetting(rows, m)).to_dict()
                                       for m in CL_METHODS]}  # fmt: skip


def forgetting_episodes(run: dict[str, Any], split: str) -> dict[str, np.ndarray]:
    """Per earlier task, per evaluation episode: R[j][j] - R[T][j] (the same seeds at both stages)."""
    rows = [[np.asarray(v, dtype=float) for v in row] for row in run["matrix"][split]]
    return {t: rows[j][j] - rows[-1][j] for j, t in enumerate(run["tasks"][: len(rows) - 1])}


def against_pgt(chosen: dict[str, dict[str, Any]], method: str, split: str) -> dict[str, Any]:
    """Paired on the evaluation episodes: the baseline's forgetting minus PGT's, per earlier task,
    and PGT's final average minus the baseline's (both methods see the same seeds in the same order)."""
    base, pgt = forgetting_episodes(chosen[method], split), forgetting_episodes(chosen["pgt"], split)
    final = {k: np.concatenate([np.asarray(v, dtype=float) for v in chosen[k]["matrix"][split][-1]]) for k in (method, "pgt")}
    return {"forgetting": {t: diff(base[t], pgt[t]) for t in base}, "final_average": diff(final["pgt"], final[method])}


def less_forgetting(rows: list[dict[str, Any]], method: str) -> list[dict[str, Any]]:
    """Per seed, split and earlier task: the baseline's forgetting minus PGT's (paired CIs)."""
    return [d for r in rows for by_split in r["against_pgt"][method].values() for d in by_split["forgetting"].values()]


def _e(e: dict[str, Any]) -> str:
    return f"{e['mean']:.3f} [{e['lo']:.3f}, {e['hi']:.3f}]"


def render(result: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    for r in result["rows"]:
        for split in r["summary"]["pgt"]:
            body = []
            for k, s in in_order(r["summary"], NAMES):
                forget = "; ".join(f"{t} {_e(f)}" for t, f in s[split]["forgetting"].items())
                bwt = s[split]["bwt"]
                body.append([NAMES[k], forget or "-", _e(bwt) if bwt else "-", _e(s[split]["average_final_ci"])])
            lines += [f"Seed {r['seed']}, {split}: forgetting per earlier task (R[j][j] − R[T][j]), BWT, final average", ""]
            lines += [*table(["method", "forgetting [95% CI]", "BWT", "final average"], body), ""]
            tasks = r["summary"]["pgt"][split]["tasks"]
            mat = []
            for k, s in in_order(r["summary"], NAMES):
                for i, row in enumerate(s[split]["matrix"]):
                    mat.append([NAMES[k], f"after {tasks[i]}", *[f"{e['mean']:.3f}" for e in row]])
            lines += [*table(["method", "stage", *tasks], mat), ""]
            vs = [[NAMES[m], "; ".join(f"{t} {diff_text(d)}" for t, d in a[split]["forgetting"].items()) or "-",
                   diff_text(a[split]["final_average"])] for m, a in in_order(r.get("against_pgt", {}), NAMES)]  # fmt: skip
            if vs:
                lines += [f"Seed {r['seed']}, {split}, paired on the evaluation episodes:", ""]
                lines += [*table(["baseline", "its forgetting − PGT's [95% CI]", "PGT − its final average"], vs), ""]
        lines += [f"Seed {r['seed']} sweeps (mean final success on validation seeds): " + "; ".join(
            f"{NAMES[k]} " + ", ".join(f"{x:g}: {v:.3f}" for x, v in pts) for k, pts in in_order(r["sweeps"], NAMES))
            + " (PGT and NCL: learning rate; EWC, ER, KD: λ at NCL's chosen learning rate).", ""]  # fmt: skip
    return lines


def plot(result: dict[str, Any], path: Path) -> Path | None:
    r = result["rows"][0]
    split = next(iter(r["summary"]["pgt"]))
    return heatmaps({NAMES[k]: s[split] for k, s in in_order(r["summary"], NAMES)}, path)


EXPERIMENT = Experiment(
    name="continual", title="Continual learning: PGT against NCL, EWC, ER and KD",
    claim="PGT avoids the forgetting that NCL, EWC, ER and KD show", run=run, render=render, plot=plot,
)  # fmt: skip
