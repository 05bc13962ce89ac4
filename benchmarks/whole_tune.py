"""Issue 13, T3 (and issue 12's wall time): a whole `goalbank tune TASK` with its defaults.

Runs the real command (`python -m goalbank.cli.app tune TASK --json`, a fresh process, a fresh
bank and runs folder) and prints its wall time against the target, then where the time went,
from the report's own per-phase clock (`seconds`) and each iteration's stages. Nothing about
the tune is changed: the same statistics are reported (paired seeds, `eval_episodes` per split
for the final goal, the same verdict rules).

    python benchmarks/whole_tune.py [--task pickup_blue_box] [--target 60] [--seed 0] [--start-from prompt]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="pickup_blue_box")
    ap.add_argument("--target", type=float, default=60.0, help="seconds (issue 13: 60 for pickup_blue_box)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start-from", default=None, help="pass --start-from to the tune (default: its own default)")
    args = ap.parse_args()
    extra = ["--start-from", args.start_from] if args.start_from else []
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "GOALBANK_HOME": os.path.join(tmp, "bank"), "GOALBANK_RUNS": os.path.join(tmp, "runs")}
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "goalbank.cli.app", "tune", args.task, "--seed", str(args.seed),
                            "--json", *extra], env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"tune failed ({p.returncode}):\n{p.stderr[-3000:]}")
    report = json.loads(p.stdout)
    print(f"goalbank tune {args.task} (defaults, seed {args.seed}): {wall:.0f} s wall = {wall / args.target:.2f}x "
          f"the {args.target:.0f} s target; stopped: {report.get('stopped')}")
    start = report.get("start") or {}
    print(f"  started from {start.get('label', 'prompt')} (prompt {start.get('prompt_score')}, "
          f"{start.get('episodes')} validation episodes per candidate)")
    for phase, s in (report.get("seconds") or {}).items():
        print(f"  {phase:24s} {s:7.1f} s  {s / wall:5.0%}")
    stages: dict[str, float] = defaultdict(float)
    for it in report.get("iterations", []):
        for stage, s in (it.get("seconds") or {}).items():
            stages[stage] += s
    for stage, s in stages.items():
        print(f"    iterations: {stage:28s} {s:7.1f} s  {s / wall:5.0%}")
    final = report["comparison"]["id"][-1]
    print(f"  {len(report.get('iterations', []))} iterations; final id {final['estimate']['mean']:.3f} "
          f"(n={final['estimate']['n']})")


if __name__ == "__main__":
    main()
