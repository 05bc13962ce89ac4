"""Issue 17: do tuning's per-task gains compound over a long horizon? (the paper's planner run)

Missions of 1-4 sub-tasks in one BabyAI room ("walk over to the gray key and head to the red
crate, then collect the blue cube"), checked by minigrid's own `BeforeInstr`/`AndInstr`. The
rule-based planner maps each clause to a bank task and the runtime (`goalbank.runtime`) runs
each sub-task with its goal. Three kinds of goal for the same sub-tasks, on the same mission
seeds (paired):

  tuned      each task's `@prod` from the bank given (`--bank`: default tunes, seed 0); a task
             whose tune tagged nothing (no goal beat the prompt) serves its prompt, and the
             results name those tasks
  prompt     the task's prompt, as the user phrased it
  canonical  the policy's training-grammar phrase

Writes benchmarks/results/long_horizon.{json,png}: success per chain length with 95% CIs, the
paired differences, and every task used.

    python benchmarks/long_horizon.py --bank BANK [--episodes 1000] [--lengths 1 2 3 4]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from goalbank.bank.store import GoalBank
from goalbank.pools import SerialEnvPool
from goalbank.progress import bar, make_progress
from goalbank.registry import get_family
from goalbank.runtime import GoalAgent, RulePlanner, TaskCatalog, run_missions
from goalbank.stats import mean_ci, paired_diff_ci, paired_test

RESULTS = Path(__file__).resolve().parent / "results"
TASKS = ["goto_grey_key", "goto_green_box", "goto_purple_key", "goto_red_box", "goto_yellow_ball",
         "pickup_blue_box", "pickup_yellow_key", "pickup_red_ball", "pickup_green_key"]
KINDS = ("tuned", "prompt", "canonical")
SEED0 = 7_000_000  # mission seeds: disjoint from every task's train and eval seeds


def serving_banks(source: GoalBank, adapter: Any, root: Path) -> tuple[dict[str, GoalBank], dict[str, str]]:
    """One bank per kind, each with one version per task tagged @prod (so every kind runs
    through the same runtime path); and, per task, what its `tuned` goal is."""
    from goalbank.evaluate import recorded_spec

    banks = {k: GoalBank(root / k) for k in KINDS}
    tuned_from: dict[str, str] = {}
    for task in TASKS:
        prod = "prod" in source.aliases(task)
        record = source.get(f"{task}@prod" if prod else f"{task}:v1")
        meta = record.meta
        spec = recorded_spec(meta)
        tuned_from[task] = record.ref if prod else f"{record.ref} (the prompt: its tune tagged no better goal)"
        goals = {"tuned": record.goal, "prompt": adapter.initial_goal(spec.prompt),
                 "canonical": adapter.initial_goal({"kind": "text", "text": spec.canonical_prompt})}
        for kind, goal in goals.items():
            rec = banks[kind].put(task, goal, prompt=meta.prompt, adapter=meta.adapter,
                                  policy_fingerprint=meta.policy_fingerprint, method=f"long-horizon {kind}",
                                  config=meta.config, provenance={"from": record.ref, "kind": kind})
            banks[kind].tag(f"{task}:v{rec.version}", "prod")
    return banks, tuned_from


def choices(catalog: TaskCatalog) -> list[dict[str, str]]:
    return [dict(instr=e.env["instr"], color=e.env["color"], obj_type=e.env["obj_type"], phrase=e.phrases[0])
            for e in catalog.entries]


def summarise(values: dict[str, list[float]], in_order: dict[str, list[float]]) -> dict[str, Any]:
    row: dict[str, Any] = {k: {"success": mean_ci(v).to_dict(), "in_order": mean_ci(in_order[k]).to_dict()}
                           for k, v in values.items()}
    for other in ("prompt", "canonical"):
        d = paired_diff_ci(values["tuned"], values[other])
        row[f"tuned - {other}"] = {**d.to_dict(), "p": paired_test(values["tuned"], values[other])}
    p = row["prompt"]["success"]["mean"]
    row["relative_improvement_vs_prompt"] = (row["tuned"]["success"]["mean"] - p) / p if p > 0 else None
    return row


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    lengths = [int(k) for k in result["by_length"]]
    for kind, colour in zip(KINDS, ("tab:blue", "tab:grey", "tab:orange"), strict=True):
        rows = [result["by_length"][str(k)][kind]["success"] for k in lengths]
        mean = [r["mean"] for r in rows]
        err = [[r["mean"] - r["lo"] for r in rows], [r["hi"] - r["mean"] for r in rows]]
        ax.errorbar(lengths, mean, yerr=err, marker="o", capsize=3, label=kind, color=colour)
    ax.set_xticks(lengths)
    ax.set_xlabel("sub-tasks in the mission")
    ax.set_ylabel("mission success (minigrid's check)")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"BabyAI missions, rule planner, {result['episodes']} paired seeds per length")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bank", required=True, help="a bank holding default tunes of the tasks above")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--lengths", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--out", type=Path, default=RESULTS / "long_horizon.json")
    args = ap.parse_args()
    t0 = time.time()
    family = get_family("babyai")
    adapter = family.build_adapter(None, {})
    with tempfile.TemporaryDirectory() as tmp:
        banks, tuned_from = serving_banks(GoalBank(args.bank), adapter, Path(tmp))
        catalog = TaskCatalog.from_bank(banks["tuned"], "prod")
        seeds = list(range(SEED0, SEED0 + args.episodes))
        by_length: dict[str, Any] = {}
        with make_progress() as progress:
            for k in args.lengths:
                values: dict[str, list[float]] = {}
                in_order: dict[str, list[float]] = {}
                for kind in KINDS:
                    agent = GoalAgent(adapter, banks[kind], num_envs=args.envs, follow="prod", salt="long-horizon")
                    agent.set_task(TASKS[0])
                    pool = SerialEnvPool(family.load("missions")(choices=choices(catalog), chain_length=k), args.envs)
                    with bar(progress, f"{k} sub-task(s), {kind}", len(seeds)) as advance:
                        out = run_missions(agent, pool, seeds, RulePlanner(), catalog, on_end=lambda o: advance())
                    pool.close()
                    assert not any(o.outcome == "missing" for o in out), "a planned task is missing from the bank"
                    values[kind] = [float(o.success) for o in out]
                    in_order[kind] = [float(o.in_order) for o in out]
                by_length[str(k)] = summarise(values, in_order)
    result = {"episodes": args.episodes, "seeds": [SEED0, SEED0 + args.episodes - 1], "tasks": TASKS,
              "tuned_goals": tuned_from, "planner": "rules", "by_length": by_length,
              "seconds": round(time.time() - t0, 1),
              "command": "python benchmarks/long_horizon.py " + " ".join(f"--{k} {v}" for k, v in vars(args).items()
                                                                        if k not in ("out",))}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    plot(result, args.out.with_suffix(".png"))
    for k, row in by_length.items():
        cells = "  ".join(f"{kind} {row[kind]['success']['mean']:.3f}" for kind in KINDS)
        d = row["tuned - prompt"]
        print(f"{k} sub-task(s): {cells}  tuned - prompt {d['mean']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}]")
    print(f"wrote {args.out} and {args.out.with_suffix('.png')} in {result['seconds']:.0f} s")


if __name__ == "__main__":
    main()
