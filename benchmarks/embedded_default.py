"""The evidence for the embedded default: PGT vs the prompt, BC on positives, and the
canonical phrase, on BabyAI, in and out of distribution, on paired seeds with 95% CIs.

    python benchmarks/embedded_default.py                 # 3 tasks x 2 tuning seeds + robustness
    python benchmarks/embedded_default.py --quick         # a small smoke run

For every (task, seed) it runs `goalbank.algorithm.tune` (3 iterations, the per-task defaults), BC
on positives (goal only, the first iteration's data), and evaluates the canonical-grammar
phrase on the same evaluation seeds. It then tunes one task from 5 different initial prompts
(the paper's robustness experiment). Writes JSON and a PNG in the style of the paper's
iteration figure to benchmarks/results/.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.config import TuneConfig
from goalbank.evaluate import evaluate_goal
from goalbank.progress import make_progress
from goalbank.registry import get_family
from goalbank.stats import mean_ci, paired_diff_ci, paired_test, relative_improvement
from goalbank.tasks import load_task

ROBUSTNESS_PROMPTS = [
    "collect the blue cube",
    "get me that blue box",
    "grab the azure crate",
    "pick the blue container up",
    "blue box please",
]


def est(values: np.ndarray) -> dict[str, Any]:
    return mean_ci(values).to_dict()


def run_one(
    task: str, seed: int, episodes: int, overrides: dict[str, Any], console: Console
) -> dict[str, Any]:
    spec = load_task(task)
    adapter = get_family("babyai").build_adapter(spec)
    cfg = TuneConfig.resolve(adapter, spec.tuning, {**overrides, "seed": seed, "eval_episodes": episodes})
    out: dict[str, Any] = {
        "task": task,
        "seed": seed,
        "prompt": spec.prompt["text"],
        "canonical": spec.canonical_prompt,
    }
    with tempfile.TemporaryDirectory() as tmp, make_progress(console) as progress:
        t0 = time.perf_counter()
        report = tune(spec, adapter, GoalBank(Path(tmp) / "bank"), cfg, progress=progress, log=console.print)
        out["pgt_seconds"] = round(time.perf_counter() - t0, 1)
        bc = tune(
            spec,
            adapter,
            GoalBank(Path(tmp) / "bc"),
            TuneConfig.resolve(
                adapter,
                spec.tuning,
                {
                    **overrides,
                    "seed": seed,
                    "eval_episodes": episodes,
                    "loss": "bc",
                    "iterations": 1,
                    "preflight_episodes": 0,
                },
            ),
            progress=progress,
            log=console.print,
        )
        canonical_goal = adapter.initial_goal({"kind": "text", "text": spec.canonical_prompt})
        out["preflight"] = report.preflight
        out["notes"] = report.notes + [f"bc: {n}" for n in bc.notes]
        for split in spec.eval:
            base = report.baseline[split].values
            stages = {
                "prompt": base,
                **{f"iter{i + 1}": ev[split].values for i, ev in enumerate(report.evals)},
            }
            stages["bc"] = bc.evals[0][split].values if bc.evals else base
            stages["canonical"] = evaluate_goal(
                adapter,
                spec,
                canonical_goal,
                split,
                episodes,
                envs=cfg.envs,
                progress=progress,
                label="canonical",
            ).values
            final = stages[f"iter{len(report.evals)}"] if report.evals else base
            out[split] = {
                "stages": {k: est(v) for k, v in stages.items()},
                "pgt_vs_prompt": paired_diff_ci(final, base).to_dict(),
                "pgt_vs_prompt_p": paired_test(final, base),
                "pgt_relative": relative_improvement(float(base.mean()), float(final.mean())),
                "pgt_vs_bc": paired_diff_ci(final, stages["bc"]).to_dict(),
                "pgt_vs_canonical": paired_diff_ci(final, stages["canonical"]).to_dict(),
            }
    return out


def run_robustness(
    task: str, prompts: list[str], episodes: int, overrides: dict[str, Any], console: Console
) -> list[dict[str, Any]]:
    import dataclasses

    base_spec = load_task(task)
    adapter = get_family("babyai").build_adapter(base_spec)
    rows = []
    for text in prompts:
        spec = dataclasses.replace(base_spec, prompt={"kind": "text", "text": text})
        cfg = TuneConfig.resolve(
            adapter, spec.tuning, {**overrides, "eval_episodes": episodes, "preflight_episodes": 0}
        )
        with tempfile.TemporaryDirectory() as tmp, make_progress(console) as progress:
            report = tune(
                spec, adapter, GoalBank(Path(tmp) / "bank"), cfg, progress=progress, log=console.print
            )
        row = {"prompt": text}
        for split in spec.eval:
            base = report.baseline[split].values
            final = report.evals[-1][split].values if report.evals else base
            row[split] = {
                "prompt": est(base),
                "pgt": est(final),
                "diff": paired_diff_ci(final, base).to_dict(),
            }
        rows.append(row)
    return rows


def check_targets(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The issue's targets, evaluated honestly (CIs must clear)."""
    per_task: dict[str, list[bool]] = {}
    beats_bc, reaches_canonical = [], []
    for r in results:
        d, rel = r["id"]["pgt_vs_prompt"], r["id"]["pgt_relative"]
        ok = d["lo"] > 0 and (d["mean"] >= 0.15 or (rel is not None and rel >= 0.40))
        per_task.setdefault(r["task"], []).append(ok)
        for split in ("id", "ood"):
            beats_bc.append(r[split]["pgt_vs_bc"]["hi"] >= 0)  # PGT >= BC: not significantly below
            reaches_canonical.append(r[split]["pgt_vs_canonical"]["hi"] >= 0)
    tasks_ok = [t for t, oks in per_task.items() if all(oks)]
    return {
        "tasks_beating_prompt_all_seeds": tasks_ok,
        "target_3_tasks": len(tasks_ok) >= 3,
        "pgt_ge_bc": all(beats_bc),
        "pgt_reaches_canonical": all(reaches_canonical),
        "pgt_ge_bc_fraction": float(np.mean(beats_bc)),
        "reaches_canonical_fraction": float(np.mean(reaches_canonical)),
    }


def plot(results: list[dict[str, Any]], robustness: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r["task"] for r in results}, key=[r["task"] for r in results].index)
    fig, axes = plt.subplots(
        1, len(tasks) + (1 if robustness else 0), figsize=(4.2 * (len(tasks) + 1), 3.6), squeeze=False
    )
    for ax, task in zip(axes[0], tasks, strict=False):
        for r in (r for r in results if r["task"] == task):
            for split, color in (("id", "black"), ("ood", "saddlebrown")):
                st = r[split]["stages"]
                keys = ["prompt", *sorted(k for k in st if k.startswith("iter"))]
                m = [st[k]["mean"] for k in keys]
                err = [
                    [st[k]["mean"] - st[k]["lo"] for k in keys],
                    [st[k]["hi"] - st[k]["mean"] for k in keys],
                ]
                ls = "-" if r["seed"] == 0 else "--"
                ax.errorbar(
                    range(len(keys)),
                    m,
                    yerr=err,
                    color=color,
                    ls=ls,
                    marker="o",
                    capsize=2,
                    label=f"{split} seed {r['seed']}",
                )
                ax.axhline(st["canonical"]["mean"], color=color, ls=":", lw=1)
                ax.plot([len(keys) - 1 + 0.15], [st["bc"]["mean"]], marker="s", color=color, mfc="none")
        ax.set_xticks(range(4), ["prompt", "it 1", "it 2", "it 3"])
        ax.set_title(task, fontsize=9)
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel("success (95% CI); dotted: canonical; □: BC")
    axes[0][0].legend(fontsize=6)
    if robustness:
        ax = axes[0][-1]
        for row in robustness:
            ax.plot(
                [0, 1],
                [row["id"]["prompt"]["mean"], row["id"]["pgt"]["mean"]],
                marker="o",
                label=row["prompt"],
            )
        ax.set_xticks([0, 1], ["prompt", "PGT it 3"])
        ax.set_title("robustness: 5 initial prompts (id)", fontsize=9)
        ax.set_ylim(0, 1)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["pickup_blue_box", "pickup_red_ball", "goto_grey_key"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--robustness-task", default="pickup_blue_box")
    ap.add_argument("--no-robustness", action="store_true")
    ap.add_argument("--robustness-episodes", type=int, default=500)
    ap.add_argument("--quick", action="store_true", help="1 task, 1 seed, 200 episodes, 1 iteration")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "embedded_default")
    args = ap.parse_args()
    # the protocol these committed results were made with: the paper's fixed 3 iterations from the
    # prompt, every iteration on all eval episodes (benchmarks/prompt_rescue.py runs the defaults)
    overrides: dict[str, Any] = {"stop_rule": "fixed", "iterations": 3, "start_from": "prompt",
                                 "min_winners": 0, "max_epochs": 0, "intermediate_eval_episodes": args.episodes}
    if args.quick:
        args.tasks, args.seeds, args.episodes, args.no_robustness = args.tasks[:1], [0], 200, True
        overrides = {**overrides, "iterations": 1, "intermediate_eval_episodes": 200}
    console = Console(stderr=True)
    t0 = time.perf_counter()
    results = [run_one(t, s, args.episodes, overrides, console) for t in args.tasks for s in args.seeds]
    robustness = (
        []
        if args.no_robustness
        else run_robustness(
            args.robustness_task, ROBUSTNESS_PROMPTS, args.robustness_episodes, overrides, console
        )
    )
    targets = check_targets(results)
    out = {
        "episodes": args.episodes,
        "results": results,
        "robustness": robustness,
        "targets": targets,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(out, indent=1) + "\n")
    plot(results, robustness, args.out.with_suffix(".png"))
    table = Table(title=f"embedded default: success rate, {args.episodes} paired eval seeds, 95% CI")
    for c in (
        "task",
        "seed",
        "split",
        "prompt",
        "iter 1",
        "iter 2",
        "iter 3",
        "BC",
        "canonical",
        "PGT - prompt",
    ):
        table.add_column(c)
    for r in results:
        for split in ("id", "ood"):
            st = r[split]["stages"]

            def cell(k: str, st: dict = st) -> str:
                return f"{st[k]['mean']:.3f} ±{(st[k]['hi'] - st[k]['lo']) / 2:.3f}" if k in st else "-"

            d = r[split]["pgt_vs_prompt"]
            table.add_row(
                r["task"],
                str(r["seed"]),
                split,
                cell("prompt"),
                cell("iter1"),
                cell("iter2"),
                cell("iter3"),
                cell("bc"),
                cell("canonical"),
                f"{d['mean']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}]",
            )
    Console().print(table)
    for row in robustness:
        Console().print(
            f"robustness {row['prompt']!r}: id {row['id']['prompt']['mean']:.3f} -> {row['id']['pgt']['mean']:.3f}"
            f"  ood {row['ood']['prompt']['mean']:.3f} -> {row['ood']['pgt']['mean']:.3f}"
        )
    Console().print(f"targets: {targets}")
    Console().print(
        f"wrote {args.out.with_suffix('.json')} and {args.out.with_suffix('.png')} ({out['seconds']} s)"
    )


if __name__ == "__main__":
    main()
