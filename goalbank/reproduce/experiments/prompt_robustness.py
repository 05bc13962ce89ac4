"""8. Robustness to the initial prompt: 5 prompts per task, each curve against the canonical phrase.

The prompts were written before any was scored (goalbank.reproduce.config.ROBUSTNESS_PROMPTS).
The paper's claim: whatever the initial prompt, the tuned goal ends above the best human prompt;
each result is also set against the canonical phrase, the yardstick the issue asks for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.plots import curves
from goalbank.reproduce.runs import Runner, final_stage
from goalbank.reproduce.tables import diff, diff_text, score, table, verdict


def run(runner: Runner, cells: CellStore) -> dict[str, Any]:
    """Every prompt on every tuning seed: from a poor phrasing, one seed's outcome is no evidence
    (the 2026-12-14 code took "grab the azure crate" from 0.03 to 0.93 on seed 0, to 0.43 on seed 1)."""
    rows, vs_best, vs_canonical = [], [], []
    for task, prompts in runner.ordered(tuple(runner.cfg.robustness.items())):
        best = max(prompts, key=lambda p: runner.prompt_sweep_cell(cells, task, p))  # chosen on validation seeds
        canonical = runner.canonical_cell(cells, task)
        for seed in runner.ordered(runner.cfg.seeds):
            runs = [runner.goal_cell(cells, task, seed, prompt=p) for p in prompts]
            best_start = runs[prompts.index(best)]["stages"]["prompt"]
            for r in runs:
                final = final_stage(r)
                rows.append({"task": task, "seed": seed, "prompt": r["prompt"], "stages": r["stages"],
                             "canonical": canonical, "best_prompt": best,
                             "vs_best_prompt": {s: diff(final[s], best_start[s]) for s in final},
                             "vs_canonical": {s: diff(final[s], canonical[s]) for s in final if s in canonical}})  # fmt: skip
                vs_best += list(rows[-1]["vs_best_prompt"].values())
                vs_canonical += list(rows[-1]["vs_canonical"].values())
    return {"rows": rows, "verdicts": [
        verdict("from every initial prompt, the tuned goal beats the best initial prompt (chosen on validation seeds)",
                vs_best).to_dict(),
        verdict("from every initial prompt, the tuned goal reaches the canonical phrase (never significantly below it)",
                vs_canonical, kind="matches").to_dict(),
    ]}  # fmt: skip


def render(result: dict[str, Any]) -> list[str]:
    body = []
    for r in result["rows"]:
        final = final_stage(r)
        for split in final:
            canon = r["canonical"].get(split)
            body.append([r["task"], str(r["seed"]), f"\"{r['prompt']}\"", split, score(r["stages"]["prompt"][split]), score(final[split]),
                         score(canon) if canon else "-", diff_text(r["vs_best_prompt"][split]),
                         diff_text(r["vs_canonical"][split]) if split in r.get("vs_canonical", {}) else "-"])  # fmt: skip
    return table(["task", "seed", "initial prompt", "split", "prompt", "PGT final", "canonical",
                  "PGT − best initial prompt", "PGT − canonical"], body)  # fmt: skip


def plot(result: dict[str, Any], path: Path) -> Path | None:
    panels: dict[str, dict[str, list[Any]]] = {}
    lines: dict[str, dict[str, float]] = {}
    n = 0
    for r in result["rows"]:
        keys = ["prompt", *sorted((k for k in r["stages"] if k.startswith("iter")), key=lambda k: int(k[4:]))]
        n = max(n, len(keys))
        panel = f"{r['task']} seed {r['seed']} (id)"
        panels.setdefault(panel, {})[r["prompt"]] = [r["stages"][k]["id"] for k in keys]
        if r["canonical"].get("id"):
            lines.setdefault(panel, {})["canonical"] = float(np.mean(r["canonical"]["id"]))
    return curves(panels, lines, ["prompt", *[f"it {i}" for i in range(1, n)]], path)


EXPERIMENT = Experiment(
    name="prompt_robustness", title="Robustness to the initial prompt",
    claim="PGT is robust to the initial prompt", run=run, render=render, plot=plot,
)  # fmt: skip
