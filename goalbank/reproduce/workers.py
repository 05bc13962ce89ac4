"""`goalbank reproduce --workers N`: N processes on one report folder, one per core.

A tuning cell runs best on one core (the simulator is single-threaded Python), so a machine's
cores are used by running more workers, not more threads. The extra workers are plain
`goalbank reproduce` processes on the same folder: cell claims (cells.py) split the work, so
this module only starts them, keeps their output in `OUT/workers/`, and reports a failure.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from goalbank.errors import GoalbankError

#: the command a person typed, which every worker records in config.json
COMMAND_ENV = "GOALBANK_REPRODUCE_COMMAND"


@dataclass
class Worker:
    number: int
    process: subprocess.Popen
    log: Path


def threads_per_worker(workers: int, cores: int) -> int:
    return max(1, cores // workers)


def start_workers(out: Path, args: list[str], extra: int, threads: int, command: str, started: list[Worker]) -> None:
    """Start `extra` more `goalbank reproduce ARGS` processes on `out`, output to OUT/workers/;
    each is added to `started` as it starts, so an interruption meanwhile can still stop it."""
    logs = out / "workers"
    logs.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "COLUMNS": "120", "NO_COLOR": "1", COMMAND_ENV: command}
    for k in range(2, extra + 2):  # the command's own process is worker 1
        log = logs / f"worker-{k}.log"
        with log.open("a") as f:  # a resumed run's log follows the earlier one's
            proc = subprocess.Popen([sys.executable, "-m", "goalbank.cli.app", "reproduce", "--out", str(out), *args],
                                    stdout=f, stderr=subprocess.STDOUT, env=env)  # fmt: skip
        started.append(Worker(k, proc, log))


def stop_workers(workers: list[Worker], grace_s: float = 30.0) -> None:
    """On an interruption: stop the others too (their finished cells are kept); a worker that
    has not stopped `grace_s` seconds after SIGTERM is killed."""
    for w in workers:
        if w.process.poll() is None:
            w.process.terminate()
    for w in workers:
        try:
            w.process.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            w.process.kill()
            w.process.wait()


def finish_workers(workers: list[Worker]) -> None:
    """Wait for the other workers; a failed one is an error naming its log."""
    failed = [w for w in workers if w.process.wait() != 0]
    if failed:
        w = failed[0]
        raise GoalbankError(f"reproduce worker {w.number} failed (exit {w.process.returncode}); its output is in {w.log}",
                            hint="rerun the same command: every finished cell is kept")  # fmt: skip


__all__ = ["COMMAND_ENV", "Worker", "finish_workers", "start_workers", "stop_workers", "threads_per_worker"]
