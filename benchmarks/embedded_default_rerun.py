"""Issue 13's check that the speed work changed no result: rerun embedded_default.py's
pickup_blue_box, both seeds, with the hyperparameters the committed results were made with
(lr 1e-3, no projection, 5 checkpoints, no fresh-seed stop test), and compare each gain with the
committed CI. Writes benchmarks/results/embedded_default_rerun.json.

    python benchmarks/embedded_default_rerun.py
"""
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import embedded_default as ed
from rich.console import Console

over = {"stop_rule": "fixed", "iterations": 3, "start_from": "prompt", "min_winners": 0, "max_epochs": 0,
        "intermediate_eval_episodes": 1000, "lr": 1e-3, "project": False, "checkpoints": 5, "stop_episodes": 0}
console = Console(stderr=True)
t0 = time.perf_counter()
results = [ed.run_one("pickup_blue_box", s, 1000, over, console) for s in (0, 1)]
committed = json.loads((Path(__file__).parent / "results" / "embedded_default.json").read_text())["results"]
old = {(r["task"], r["seed"]): r for r in committed}
rows = []
for r in results:
    o = old[(r["task"], r["seed"])]
    for split in ("id", "ood"):
        n, c = r[split]["pgt_vs_prompt"], o[split]["pgt_vs_prompt"]
        rows.append({"task": r["task"], "seed": r["seed"], "split": split, "new_gain": n, "committed_gain": c,
                     "new_within_committed_ci": c["lo"] <= n["mean"] <= c["hi"],
                     "cis_overlap": n["lo"] <= c["hi"] and c["lo"] <= n["hi"],
                     "new_stages": {k: v["mean"] for k, v in r[split]["stages"].items()},
                     "committed_stages": {k: v["mean"] for k, v in o[split]["stages"].items()}})
out = {"command": "python benchmarks/embedded_default_rerun.py",
       "overrides": over, "seconds": round(time.perf_counter() - t0, 1), "rows": rows,
       "pgt_seconds": [r["pgt_seconds"] for r in results]}
(Path(__file__).parent / "results" / "embedded_default_rerun.json").write_text(json.dumps(out, indent=1))
print(json.dumps(rows, indent=1))
