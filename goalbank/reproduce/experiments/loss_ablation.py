"""3. The loss ablation: DPO, IPO and SLiC-HF on the same data.

One iteration from the prompt, so every loss sees exactly the same rollouts and pairs (same
seeds, same g_ref). Every loss gets the same two-step sweep, scored by the final goal's success
on fresh validation seeds: the learning rate over the goal grid at the middle of the loss's own
grid (extended past an edge it chooses, as every learning-rate sweep is), then its own parameter
(DPO's β, IPO's τ, SLiC's margin δ) at the chosen rate. The
adapter's default learning rate was measured with DPO, so sweeping it keeps that from
favouring DPO.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.plots import bar_panels, seed_split_panels
from goalbank.reproduce.runs import Runner, best_of_sweep, final_stage, lr_sweep
from goalbank.reproduce.tables import diff, diff_text, in_order, score, table, verdict

#: the losses in the table's column order (`in_order`: a result read back from JSON has its keys sorted)
LOSSES: tuple[str, ...] = ("dpo", "ipo", "slic")
#: each loss as the table and the figure name it
NAMES: dict[str, str] = {"dpo": "DPO", "ipo": "IPO", "slic": "SLiC-HF"}


def grid(runner: Runner) -> dict[str, list[dict[str, Any]]]:
    c = runner.cfg
    return {"dpo": [{"beta": b} for b in c.betas], "ipo": [{"ipo_tau": t} for t in c.ipo_taus],
            "slic": [{"slic_delta": d} for d in c.slic_deltas]}  # fmt: skip


def sweep(runner: Runner, cells: CellStore, task: str, seed: int, loss: str,
          points: list[dict[str, Any]]) -> dict[str, Any]:
    """The learning rate at the middle point, then the point at the chosen rate (one run per rate
    and per other point: 6 for the default grids, more where the rate's grid steps past an edge)."""
    def run(lr: float, point: dict[str, Any]) -> dict[str, Any]:
        return runner.goal_cell(cells, task, seed, loss=loss, iterations=1, lr=lr, **point)

    middle = points[len(points) // 2]
    by_lr = lr_sweep(lambda lr: run(lr, middle), runner.cfg.goal_lrs, runner.reverse)
    lr = best_of_sweep(by_lr)["lr"]
    by_point = [run(lr, p) for p in points]
    chosen = best_of_sweep(by_point)
    return {"final": final_stage(chosen), "prompt": chosen["stages"]["prompt"],
            "chosen": {"lr": lr, **points[by_point.index(chosen)]},
            "lr_sweep": [[r["lr"], r["sweep_score"]] for r in by_lr], "lr_sweep_at": middle,
            "sweep": [[p, r["sweep_score"]] for p, r in zip(points, by_point, strict=True)]}  # fmt: skip


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    rows, verdicts_in = [], {"ipo": [], "slic": []}
    for task in runner.ordered(runner.cfg.compare_tasks):
        for seed in runner.ordered(runner.cfg.seeds):
            losses = {loss: sweep(runner, cells, task, seed, loss, points) for loss, points in grid(runner).items()}
            cell: dict[str, Any] = {"task": task, "seed": seed, "prompt": losses["dpo"]["prompt"], "losses": losses}
            for loss in ("ipo", "slic"):  # "also work": a significant gain over the prompt
                f = losses[loss]["final"]
                verdicts_in[loss] += [diff(f[s], cell["prompt"][s]) for s in f]
            rows.append(cell)
    return {"rows": rows, "verdicts": [verdict(f"{NAMES[name]} also improves on the prompt", d).to_dict()
                                       for name, d in verdicts_in.items()]}  # fmt: skip


def render(result: dict[str, Any]) -> list[str]:
    body = []
    for r in result["rows"]:
        for split in r["prompt"]:
            cells = [f"{score(v['final'][split])} ({', '.join(f'{k} {x:g}' for k, x in v['chosen'].items())})"
                     for _, v in in_order(r["losses"], LOSSES)]  # fmt: skip
            d = r["losses"]
            body.append([r["task"], r["seed"], split, score(r["prompt"][split]), *cells,
                         diff_text(diff(d["ipo"]["final"][split], d["dpo"]["final"][split])),
                         diff_text(diff(d["slic"]["final"][split], d["dpo"]["final"][split]))])  # fmt: skip
    lines = ["After 1 iteration, on identical rollouts and pairs. Each loss's learning rate and own parameter come",
             "from the same two-step sweep (the rate at the middle of its grid, extended past an edge it chooses, then",
             "the parameter at that rate).", ""]
    lines += table(["task", "seed", "split", "prompt", *(NAMES[k] for k in LOSSES), "IPO − DPO", "SLiC − DPO"], body)
    lines += ["", "Sweeps (final success on the sweep's validation seeds):", ""]
    lines += table(["task", "seed", "loss", "lr → sweep score (at)", "setting → sweep score (at the chosen lr)"],
                   [[r["task"], r["seed"], NAMES[loss],
                     ", ".join(f"{lr:g}: {s:.3f}" for lr, s in v.get("lr_sweep", [])) + f" ({_point(v.get('lr_sweep_at', {}))})",
                     ", ".join(f"{_point(p)}: {s:.3f}" for p, s in v["sweep"])]
                    for r in result["rows"] for loss, v in in_order(r["losses"], LOSSES)])  # fmt: skip
    return lines


def _point(p: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in p.items())


def plot(result: dict[str, Any], path: Path) -> Path | None:
    def methods(r: dict[str, Any], s: str) -> dict[str, list[float]]:
        return {"prompt": r["prompt"][s], **{NAMES[k]: v["final"][s] for k, v in in_order(r["losses"], LOSSES)}}

    return bar_panels(seed_split_panels(result["rows"], "prompt", methods), path)


EXPERIMENT = Experiment(
    name="loss_ablation", title="DPO, IPO and SLiC-HF on the same data",
    claim="IPO and SLiC-HF also work", run=run, render=render, plot=plot,
)  # fmt: skip
