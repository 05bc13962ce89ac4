"""1. The gain table: PGT against the prompt, per iteration, with the paper's relative gain.

Every task tried is reported, the ones with no room included. Each (task, seed) is one PGT run
with the shared protocol and the task's default hyperparameters (the same run that experiment 2
reuses when its learning-rate grid contains the default).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.plots import curves
from goalbank.reproduce.runs import Runner, final_stage
from goalbank.reproduce.tables import diff, diff_text, relative, score, table, verdict


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    rows, diffs, no_room = [], [], []
    for task in runner.ordered((*runner.cfg.tasks, *runner.cfg.no_room_tasks)):
        canonical = runner.canonical_cell(cells, task)
        for seed in runner.ordered(runner.cfg.seeds):
            r = runner.goal_cell(cells, task, seed)
            rows.append({"task": task, "seed": seed, "prompt": r["prompt"], "stages": r["stages"],
                         "canonical": canonical, "room": task in runner.cfg.tasks, "seconds": r["seconds"]})  # fmt: skip
            final = final_stage(r)
            (diffs if task in runner.cfg.tasks else no_room).extend(diff(final[s], r["stages"]["prompt"][s]) for s in final)
    # the second is goalbank's own promise, not the paper's: tuning a task with nothing to gain must not hurt it
    return {"rows": rows, "verdicts": [
        verdict("PGT beats the prompt (tasks with room, every seed and split)", diffs).to_dict(),
        verdict("(goalbank's, not the paper's) PGT never does significantly worse than the prompt on a task "
                "without room", no_room, kind="matches").to_dict(),
    ]}  # fmt: skip


def render(result: dict[str, Any]) -> list[str]:
    rows = result["rows"]
    iters = max((len([k for k in r["stages"] if k.startswith("iter")]) for r in rows), default=0)
    header = ["task (prompt)", "seed", "split", "prompt", *[f"PGT it {i + 1}" for i in range(iters)],
              "Δ (relative)", "canonical", "PGT − prompt [95% CI]"]  # fmt: skip
    body = []
    for r in rows:
        for split, base in r["stages"]["prompt"].items():
            its = [r["stages"].get(f"iter{i + 1}", {}).get(split) for i in range(iters)]
            last = next((v for v in reversed(its) if v is not None), base)
            canon = r["canonical"].get(split)
            body.append([f"{r['task']} (\"{r['prompt']}\")" + ("" if r["room"] else " — no room"), r["seed"], split,
                         score(base), *[score(v) if v is not None else "-" for v in its], relative(base, last),
                         score(canon) if canon else "-", diff_text(diff(last, base))])  # fmt: skip
    return table(header, body)


def plot(result: dict[str, Any], path: Path) -> Path | None:
    panels: dict[str, dict[str, list[Any]]] = {}
    lines: dict[str, dict[str, float]] = {}
    for r in result["rows"]:
        keys = ["prompt", *sorted((k for k in r["stages"] if k.startswith("iter")), key=lambda k: int(k[4:]))]
        for split in r["stages"]["prompt"]:
            panels.setdefault(r["task"], {})[f"{split} seed {r['seed']}"] = [r["stages"][k][split] for k in keys]
            if r["canonical"].get(split):
                v = r["canonical"][split]
                lines.setdefault(r["task"], {})[f"canonical {split}"] = sum(v) / len(v)
    iters = max(len([k for k in r["stages"] if k.startswith("iter")]) for r in result["rows"])
    return curves(panels, lines, ["prompt", *[f"it {i + 1}" for i in range(iters)]], path)


EXPERIMENT = Experiment(
    name="gain_table", title="PGT against the prompt, per iteration",
    claim="PGT beats the prompt, with a relative gain per task", run=run, render=render, plot=plot,
)  # fmt: skip
