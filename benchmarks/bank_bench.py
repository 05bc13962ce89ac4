"""Bank speed on this machine: build N versions with the real `put`, then time the reads.

    python benchmarks/bank_bench.py --versions 10000 --tasks 20

Prints measured numbers only; targets (issue 2): list < 1 s reading every header of a 10k-version
bank, load < 20 ms, and `goalbank list` on a 2,000-version bank < 1 s as a whole process.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from rich.progress import track

from goalbank import load
from goalbank.bank.store import GoalBank


def build(root: Path, versions: int, tasks: int, dim: int) -> float:
    bank = GoalBank(root)
    t0 = time.perf_counter()
    for i in track(range(versions), description=f"put {versions} versions"):
        task = f"task{i % tasks:03d}"
        bank.put(
            task,
            torch.randn(dim),
            prompt=f"prompt for {task}",
            adapter="bench",
            policy_fingerprint="fp",
            metrics={"id": {"mean": 0.5, "lo": 0.45, "hi": 0.55, "n": 1000, "seed_set": "id"}},
        )
    return time.perf_counter() - t0


def timeit(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def report(name: str, times: list[float]) -> None:
    ms = [t * 1e3 for t in times]
    print(f"{name:<46} median {statistics.median(ms):9.2f} ms   min {min(ms):9.2f} ms   (n={len(ms)})")


def cli_seconds(root: Path, args: list[str], repeat: int) -> list[float]:
    env = dict(os.environ, GOALBANK_HOME=str(root), COLUMNS="200")
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "goalbank.cli.app", *args], env=env, check=True, stdout=subprocess.DEVNULL
        )
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--versions", type=int, default=10_000)
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--dim", type=int, default=512)
    ap.add_argument("--cli-versions", type=int, default=2_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "bank"
        secs = build(root, args.versions, args.tasks, args.dim)
        print(
            f"\nbuilt {args.versions} versions in {args.tasks} tasks ({args.dim}-d): {secs:.1f} s "
            f"({secs / args.versions * 1e3:.2f} ms per put)\n"
        )
        bank = GoalBank(root)
        tasks = bank.tasks()

        def list_all_headers() -> None:
            for t in bank.tasks():
                for v in bank.versions(t):
                    bank.read_header_info(t, v)

        def list_all_indexed() -> None:
            for t in bank.tasks():
                bank.infos(t)

        def list_overview() -> None:
            for t in bank.tasks():
                bank.info(t)
                bank.aliases(t)

        report("list: overview (latest header + aliases/task)", timeit(list_overview, args.repeat))
        report(f"list: every header, uncached ({args.versions} v.)", timeit(list_all_headers, args.repeat))
        list_all_indexed()  # first call builds the per-task index cache
        report(f"list: every version via index ({args.versions} v.)", timeit(list_all_indexed, args.repeat))
        report("get (latest, integrity-checked)", timeit(lambda: bank.get(tasks[0]), 50))
        report("get (TASK:v7)", timeit(lambda: bank.get(f"{tasks[1]}:v7"), 50))
        report("load (with GoalBank path, like deployment)", timeit(lambda: load(tasks[2], bank=root), 50))
        report("verify (whole bank: checksums + values)", timeit(lambda: bank.verify(), 1))
        report("CLI `goalbank list` (whole process)", cli_seconds(root, ["list"], args.repeat))
        small = Path(tmp) / "small"
        build(small, args.cli_versions, max(1, args.tasks // 2), args.dim)
        report(
            f"CLI `goalbank list` on {args.cli_versions} versions", cli_seconds(small, ["list"], args.repeat)
        )
        report(
            f"CLI `goalbank list TASK` ({args.cli_versions // max(1, args.tasks // 2)} versions)",
            cli_seconds(small, ["list", "task000"], args.repeat),
        )
        report("CLI `goalbank --help` (floor: Python + typer)", cli_seconds(small, ["--help"], args.repeat))


if __name__ == "__main__":
    main()
