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
    rows, vs_best, vs_canonical = [], [], []
    seed = runner.cfg.seeds[0]
    for task, prompts in runner.cfg.robustness.items():
        runs = [runner.goal_cell(cells, task, seed, prompt=p) for p in prompts]
        best = max(runs, key=lambda r: runner.prompt_sweep_cell(cells, task, r["prompt"]))  # chosen on validation seeds
        canonical = runner.canonical_cell(cells, task)
        for r in runs:
            final = final_stage(r)
            rows.append({"task": task, "seed": seed, "prompt": r["prompt"], "stages": r["stages"], "canonical": canonical,
                         "vs_best_prompt": {s: diff(final[s], best["stages"]["prompt"][s]) for s in final},
                         "best_prompt": best["prompt"],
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
            body.append([r["task"], f"\"{r['prompt']}\"", split, score(r["stages"]["prompt"][split]), score(final[split]),
                         score(canon) if canon else "-", diff_text(r["vs_best_prompt"][split]),
                         diff_text(r["vs_canonical"][split]) if split in r.get("vs_canonical", {}) else "-"])  # fmt: skip
    return table(["task", "initial prompt", "split", "prompt", "PGT final", "canonical",
                  "PGT − best initial prompt", "PGT − canonical"], body)  # fmt: skip


def plot(result: dict[str, Any], path: Path) -> Path | None:
    panels: dict[str, dict[str, list[Any]]] = {}
    lines: dict[str, dict[str, float]] = {}
    n = 0
    for r in result["rows"]:
        keys = ["prompt", *sorted((k for k in r["stages"] if k.startswith("iter")), key=lambda k: int(k[4:]))]
        n = max(n, len(keys))
        panels.setdefault(f"{r['task']} (id)", {})[r["prompt"]] = [r["stages"][k]["id"] for k in keys]
        if r["canonical"].get("id"):
            lines.setdefault(f"{r['task']} (id)", {})["canonical"] = float(np.mean(r["canonical"]["id"]))
    return curves(panels, lines, ["prompt", *[f"it {i}" for i in range(1, n)]], path)


EXPERIMENT = Experiment(
    name="prompt_robustness", title="Robustness to the initial prompt",
    claim="PGT is robust to the initial prompt", run=run, render=render, plot=plot,
)  # fmt: skip
