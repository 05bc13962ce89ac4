"""A real writer process for the concurrency and crash tests: `python -m tests.bank_writer`.

Prints `ready` (then, with BANK_WRITER_WAIT_FOR_GO set, waits for a `go` line on stdin), then
one line per stored version (`N`) and per alias move (`tN`), each only once it is durable: the
crash tests kill it right after a chosen line, a barrier rather than a sleep, so the kill lands
in the next put or tag however loaded the machine is."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import torch

from goalbank.bank.store import GoalBank

ROOT = Path(__file__).resolve().parents[1]


def spawn_writer(bank: str | Path, task: str, n: int, dim: int, tag_every: int = 0, name: str = "w",
                 wait_for_go: bool = False) -> subprocess.Popen:
    """This module as a process writing `n` puts (-1: until killed) of `dim` floats to `bank`."""
    env = {**os.environ, "BANK_WRITER_WAIT_FOR_GO": "1"} if wait_for_go else None
    return subprocess.Popen(
        [sys.executable, "-m", "tests.bank_writer", str(bank), task, str(n), str(dim), str(tag_every), name],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )


def release_together(procs: list[subprocess.Popen]) -> None:
    """Start writers made with BANK_WRITER_WAIT_FOR_GO at one instant, once all have loaded."""
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()


def kill_after_lines(p: subprocess.Popen, n: int) -> int:
    """SIGKILL a bank writer right after its n-th progress line (tests/bank_writer.py), so it
    dies inside the next put or tag; returns the last version it reported stored. The barrier
    is the writer's own line, not a sleep: every round makes progress however loaded the
    machine is, and where inside the next write the kill lands varies with scheduling, which
    is the point (what the tests assert must hold at any instant)."""
    assert p.stdout.readline().strip() == "ready"
    last = 0
    for _ in range(n):
        last = max(last, int(p.stdout.readline().strip().lstrip("t")))
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    return last


def main() -> None:
    root, task, n, dim = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    tag_every = int(sys.argv[5]) if len(sys.argv) > 5 else 0
    bank = GoalBank(root, lock_timeout=60)
    print("ready", flush=True)
    if os.environ.get("BANK_WRITER_WAIT_FOR_GO"):  # a start barrier: all writers race from one instant
        assert sys.stdin.readline().strip() == "go"
    i = 0
    while n < 0 or i < n:
        rec = bank.put(
            task,
            torch.full((dim,), float(i)),
            prompt="p",
            adapter="a",
            policy_fingerprint="fp",
            provenance={"writer": sys.argv[6] if len(sys.argv) > 6 else "w", "i": i},
        )
        print(rec.version, flush=True)  # a barrier for the crash tests: this version is stored
        if tag_every and i % tag_every == 0:
            bank.tag(rec.ref, "prod")
            print(f"t{rec.version}", flush=True)  # ... and so is its alias move
        i += 1


if __name__ == "__main__":
    main()
