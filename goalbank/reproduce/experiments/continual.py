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
    for seed in runner.ordered(c.seeds):
        runs = {"pgt": lr_sweep(lambda lr, seed=seed: pgt_cell(runner, cells, seed, lr), c.goal_lrs, runner.reverse),
                "ncl": lr_sweep(lambda lr, seed=seed: weights_cell(runner, cells, seed, "ncl", lr, 0.0), c.weight_lrs,
                                runner.reverse)}
        ncl_lr = best_of_sweep(runs["ncl"])["lr"]
        for method in CL_METHODS[1:]:
            runs[method] = [weights_cell(runner, cells, seed, method, ncl_lr, s) for s in c.cl_strengths]
        chosen = {k: best_of_sweep(v) for k, v in runs.items()}
        splits = list(chosen["pgt"]["matrix"])
        rows.append({"seed": seed, "sweeps": {k: [[setting(k, r), r["sweep_score"]] for r in v] for k, v in runs.items()},
                     "sweep_outcomes": {k: [[setting(k, r), {sp: outcome(r, sp) for sp in splits}] for r in v]
                                        for k, v in runs.items()},
                     "chosen": {k: {"lr": v["lr"], "strength": v.get("strength")} for k, v in chosen.items()},
                     "summary": {k: {sp: summary(v, sp) for sp in splits} for k, v in chosen.items()},
                     "against_pgt": {m: {sp: against_pgt(chosen, m, sp) for sp in splits} for m in CL_METHODS}})  # fmt: skip
    # the paper's continual table is the final score per task: PGT's final average is tested too (this
    # verdict was added after seed 0's sequences had been seen; the forgetting verdicts were there before)
    return {"rows": rows, "verdicts": [
        *(verdict(f"PGT forgets less than {NAMES[m]}", less_forgetting(rows, m)).to_dict() for m in CL_METHODS),
        *(verdict(f"PGT's final average beats {NAMES[m]}'s (goalbank's check of the paper's table)",
                  final_average_diffs(rows, m)).to_dict() for m in CL_METHODS)]}  # fmt: skip


def swept(method: str) -> str:
    """The key a method's sweep varies: the learning rate for PGT and NCL, λ (at NCL's rate) for the regularisers."""
    return "lr" if method in ("pgt", "ncl") else "strength"


def setting(method: str, run: dict[str, Any]) -> float:
    return run[swept(method)]


def outcome(run: dict[str, Any], split: str) -> dict[str, Any]:
    """A sweep point's forgetting and final average on the evaluation seeds: how each depends on the
    setting, not only at the chosen one."""
    s = summary(run, split)
    return {"forgetting": s["forgetting"], "average_final_ci": s["average_final_ci"]}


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


def final_average_diffs(rows: list[dict[str, Any]], method: str) -> list[dict[str, Any]]:
    """Per seed and split: PGT's final average minus the baseline's (paired CIs)."""
    return [by_split["final_average"] for r in rows for by_split in r["against_pgt"][method].values()]


def _e(e: dict[str, Any]) -> str:
    return f"{e['mean']:.3f} [{e['lo']:.3f}, {e['hi']:.3f}]"


def _pm(e: dict[str, Any]) -> str:
    return f"{e['mean']:.3f} ±{(e['hi'] - e['lo']) / 2:.3f}"


def _forgetting(by_task: dict[str, Any], tasks: list[str], cell: Any = _e) -> str:
    return "; ".join(f"{t} {cell(f)}" for t, f in in_order(by_task, tasks)) or "-"


def _chosen(r: dict[str, Any]) -> str:
    ch = r["chosen"]
    rest = ", ".join(f"{NAMES[m]} λ {ch[m]['strength']:g}" for m in CL_METHODS[1:] if m in ch)
    return (f"Seed {r['seed']}, chosen on validation seeds: PGT lr {ch['pgt']['lr']:g}, NCL lr {ch['ncl']['lr']:g}"
            + (f"; {rest} (at NCL's rate)" if rest else "") + ".")


def final_table(r: dict[str, Any]) -> list[str]:
    """The paper's continual table: each task's success after the last stage, per method and split."""
    splits = list(r["summary"]["pgt"])
    tasks = r["summary"]["pgt"][splits[0]]["tasks"]
    methods = in_order(r["summary"], NAMES)
    body = [[t, sp, *(_pm(s[sp]["matrix"][-1][j]) for _, s in methods)] for j, t in enumerate(tasks) for sp in splits]
    body += [["average", sp, *(_pm(s[sp]["average_final_ci"]) for _, s in methods)] for sp in splits]
    return [f"Seed {r['seed']}, after the last task (the paper's continual table; ± is the 95% CI half-width):", "",
            *table(["task", "split", *(NAMES[k] for k, _ in methods)], body), ""]


def dependence_table(r: dict[str, Any]) -> list[str]:
    """Forgetting and final average at every sweep point: a baseline's forgetting depends on its
    learning rate and λ, so the chosen point alone would hide how."""
    if "sweep_outcomes" not in r:
        return []
    tasks = r["summary"]["pgt"][next(iter(r["summary"]["pgt"]))]["tasks"]
    body = []
    for k, points in in_order(r["sweep_outcomes"], NAMES):
        name = {"lr": "lr", "strength": "λ"}[swept(k)]
        chosen = r["chosen"][k][swept(k)]
        for x, by_split in points:
            for sp, o in by_split.items():
                body.append([NAMES[k], f"{name} {x:g}{' (chosen)' if x == chosen else ''}", sp,
                             _forgetting(o["forgetting"], tasks, _pm), _pm(o["average_final_ci"])])
    return [f"Seed {r['seed']}, every sweep point on the evaluation seeds (forgetting R[j][j] − R[T][j] per earlier "
            "task; a negative value is backward transfer):", "",
            *table(["method", "setting", "split", "forgetting", "final average"], body), ""]


def render(result: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    for r in result["rows"]:
        lines += [_chosen(r), "", *final_table(r)]
        for split in r["summary"]["pgt"]:
            tasks = r["summary"]["pgt"][split]["tasks"]
            body = []
            for k, s in in_order(r["summary"], NAMES):
                bwt = s[split]["bwt"]
                body.append([NAMES[k], _forgetting(s[split]["forgetting"], tasks), _e(bwt) if bwt else "-",
                             _e(s[split]["average_final_ci"])])
            lines += [f"Seed {r['seed']}, {split}: forgetting per earlier task (R[j][j] − R[T][j]), BWT, final average", ""]
            lines += [*table(["method", "forgetting [95% CI]", "BWT", "final average"], body), ""]
            mat = []
            for k, s in in_order(r["summary"], NAMES):
                for i, row in enumerate(s[split]["matrix"]):
                    mat.append([NAMES[k], f"after {tasks[i]}", *[f"{e['mean']:.3f}" for e in row]])
            lines += [*table(["method", "stage", *tasks], mat), ""]
            vs = [[NAMES[m], "; ".join(f"{t} {diff_text(d)}" for t, d in in_order(a[split]["forgetting"], tasks)) or "-",
                   diff_text(a[split]["final_average"])] for m, a in in_order(r.get("against_pgt", {}), NAMES)]  # fmt: skip
            if vs:
                lines += [f"Seed {r['seed']}, {split}, paired on the evaluation episodes:", ""]
                lines += [*table(["baseline", "its forgetting − PGT's [95% CI]", "PGT − its final average"], vs), ""]
        lines += dependence_table(r)
        lines += [f"Seed {r['seed']} sweeps (mean final success on validation seeds): " + "; ".join(
            f"{NAMES[k]} " + ", ".join(f"{x:g}: {v:.3f}" for x, v in pts) for k, pts in in_order(r["sweeps"], NAMES))
            + " (PGT and NCL: learning rate, stepped past an edge it chooses; EWC, ER, KD: λ at NCL's chosen rate,"
              " where λ → 0 is NCL itself).", ""]  # fmt: skip
    return lines


def plot(result: dict[str, Any], path: Path) -> Path | None:
    rows = {f"seed {r['seed']} {split}": {NAMES[k]: s[split] for k, s in in_order(r["summary"], NAMES)}
            for r in result["rows"] for split in r["summary"]["pgt"]}  # fmt: skip
    return heatmaps(rows, path)


EXPERIMENT = Experiment(
    name="continual", title="Continual learning: PGT against NCL, EWC, ER and KD",
    claim="PGT avoids the forgetting that NCL, EWC, ER and KD show", run=run, render=render, plot=plot,
)  # fmt: skip
