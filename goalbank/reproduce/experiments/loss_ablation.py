"""3. The loss ablation: DPO, IPO and SLiC-HF on the same data.

One iteration from the prompt, so every loss sees exactly the same rollouts and pairs (same
seeds, same g_ref). Each loss's own hyperparameter (DPO's β, IPO's τ, SLiC's margin δ) comes
from a small grid chosen by the final goal's success on fresh validation seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.plots import bars
from goalbank.reproduce.runs import Runner, best_of_sweep, final_stage
from goalbank.reproduce.tables import diff, diff_text, score, table, verdict


def grid(runner: Runner) -> dict[str, list[dict[str, Any]]]:
    c = runner.cfg
    return {"dpo": [{"beta": b} for b in c.betas], "ipo": [{"ipo_tau": t} for t in c.ipo_taus],
            "slic": [{"slic_delta": d} for d in c.slic_deltas]}  # fmt: skip


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    rows, verdicts_in = [], {"ipo": [], "slic": []}
    for task in runner.cfg.compare_tasks:
        for seed in runner.cfg.seeds:
            cell: dict[str, Any] = {"task": task, "seed": seed, "losses": {}}
            for loss, points in grid(runner).items():
                runs = [runner.goal_cell(cells, task, seed, loss=loss, iterations=1, **p) for p in points]
                chosen = best_of_sweep(runs)
                cell["prompt"] = chosen["stages"]["prompt"]
                cell["losses"][loss] = {"final": final_stage(chosen), "chosen": points[runs.index(chosen)],
                                        "sweep": [[p, r["sweep_score"]] for p, r in zip(points, runs, strict=True)]}  # fmt: skip
            for loss in ("ipo", "slic"):  # "also work": a significant gain over the prompt
                f = cell["losses"][loss]["final"]
                verdicts_in[loss] += [diff(f[s], cell["prompt"][s]) for s in f]
            rows.append(cell)
    return {"rows": rows, "verdicts": [verdict(f"{name.upper()} also improves on the prompt", d).to_dict()
                                       for name, d in verdicts_in.items()]}  # fmt: skip


def render(result: dict[str, Any]) -> list[str]:
    body = []
    for r in result["rows"]:
        for split in r["prompt"]:
            cells = [f"{score(v['final'][split])} ({', '.join(f'{k} {x:g}' for k, x in v['chosen'].items())})"
                     for v in r["losses"].values()]  # fmt: skip
            d = r["losses"]
            body.append([r["task"], r["seed"], split, score(r["prompt"][split]), *cells,
                         diff_text(diff(d["ipo"]["final"][split], d["dpo"]["final"][split])),
                         diff_text(diff(d["slic"]["final"][split], d["dpo"]["final"][split]))])  # fmt: skip
    lines = ["After 1 iteration, on identical rollouts and pairs. Every loss uses the adapter's default learning rate,",
             "which was measured with DPO; only each loss's own parameter is swept.", ""]
    lines += table(["task", "seed", "split", "prompt", "DPO", "IPO", "SLiC-HF", "IPO − DPO", "SLiC − DPO"], body)
    lines += ["", "Sweeps (final success on the sweep's validation seeds):", ""]
    lines += table(["task", "seed", "loss", "setting → sweep score"],
                   [[r["task"], r["seed"], loss, ", ".join(f"{next(iter(p.values())):g}: {s:.3f}" for p, s in v["sweep"])]
                    for r in result["rows"] for loss, v in r["losses"].items()])  # fmt: skip
    return lines


def plot(result: dict[str, Any], path: Path) -> Path | None:
    groups = {f"{r['task']} s{r['seed']} {s}": {"prompt": r["prompt"][s],
              **{k.upper(): v["final"][s] for k, v in r["losses"].items()}}
              for r in result["rows"] for s in r["prompt"]}  # fmt: skip
    return bars(groups, path)


EXPERIMENT = Experiment(
    name="loss_ablation", title="DPO, IPO and SLiC-HF on the same data",
    claim="IPO and SLiC also work", run=run, render=render, plot=plot,
)  # fmt: skip
