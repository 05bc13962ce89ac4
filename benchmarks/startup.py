"""Issue 13, T5: what the CLI costs before it does anything.

Times each command in a fresh interpreter (median of --repeat), against `goalbank --help`:
`tasks`, `list`, `show`, `verify` must not import torch and take <= 1.5x `--help`; `eval
--all` of one toy goal must finish within 2x the time of `import torch` alone. The bank is a
temporary one holding one toy goal (tuned first, not timed).

    python benchmarks/startup.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

PROBE = """
import sys, atexit
sys.argv = ["goalbank"] + sys.argv[1:]
atexit.register(lambda: print("TORCH" if "torch" in sys.modules else "NOTORCH", file=sys.stderr))
from goalbank.cli.app import main
main()
"""


def run(args: list[str], env: dict[str, str]) -> tuple[float, bool]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", PROBE, *args], env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"goalbank {' '.join(args)} failed:\n{p.stderr[-2000:]}")
    return seconds, "NOTORCH" not in p.stderr


def median(args: list[str], env: dict[str, str], repeat: int) -> tuple[float, bool]:
    runs = [run(args, env) for _ in range(repeat)]
    return statistics.median(r[0] for r in runs), any(r[1] for r in runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "GOALBANK_HOME": os.path.join(tmp, "bank"), "GOALBANK_RUNS": os.path.join(tmp, "runs")}
        run(["tune", "toy_right", "--iterations", "1", "--eval-episodes", "100"], env)
        help_s, _ = median(["--help"], env, args.repeat)
        print(f"goalbank --help: {help_s:.2f} s")
        for cmd in (["tasks"], ["list"], ["show", "toy_right"], ["verify"]):
            s, torch_loaded = median(cmd, env, args.repeat)
            print(f"goalbank {' '.join(cmd):16s} {s:.2f} s = {s / help_s:.2f}x --help (target <= 1.5x); "
                  f"imports torch: {torch_loaded}")
        t0 = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-c", "import torch"], check=True)
            t0.append(time.perf_counter() - start)
        torch_s = statistics.median(t0)
        eval_s, _ = median(["eval", "--all"], env, args.repeat)
        print(f"goalbank eval --all (one toy goal): {eval_s:.2f} s = {eval_s / torch_s:.2f}x `import torch` "
              f"({torch_s:.2f} s; target <= 2x)")


if __name__ == "__main__":
    main()
