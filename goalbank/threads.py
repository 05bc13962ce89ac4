"""Choosing torch's intra-op thread count for rollouts, by measuring rather than guessing.

Rollouts run the policy on small batches (one observation per env slot). On an idle machine
two threads beat one (3.8 ms against 4.9 ms for 64 BabyAI observations), but with the cores
shared, by worker processes or by other jobs, the same call took 234 ms against 39 ms: threads
that wait for each other's cores. No setting suits both, and contention changes during a run,
so `ThreadChooser` times the policy's steps under each candidate count, keeps the faster, and
probes again every `reprobe_every` steps. The count is restored when collection ends, because
optimisation (large batches) wants every thread.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import torch


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@dataclass
class ThreadChooser:
    """Probe each candidate thread count for `probe_steps` steps, then use the faster one."""

    candidates: tuple[int, ...]
    probe_steps: int = 8
    reprobe_every: int = 1000
    timings: dict[int, list[float]] = field(default_factory=dict)
    chosen: int | None = None
    steps_since_probe: int = 0

    @classmethod
    def for_rollouts(cls, workers: int) -> ThreadChooser:
        """With worker processes stepping envs on the same cores, one thread is the only
        candidate; otherwise 1 and the current count are measured against each other."""
        top = torch.get_num_threads()
        if workers > 0 or top <= 1:
            return cls(candidates=(1,))
        return cls(candidates=tuple(sorted({1, top})))

    def next_threads(self) -> int:
        """The count to use for the next step (probing while a candidate lacks timings)."""
        if len(self.candidates) == 1:
            return self.candidates[0]
        if self.chosen is not None and self.steps_since_probe >= self.reprobe_every:
            self.chosen, self.timings, self.steps_since_probe = None, {}, 0
        if self.chosen is None:
            for n in self.candidates:
                if len(self.timings.get(n, [])) < self.probe_steps:
                    return n
            self.chosen = min(self.candidates, key=lambda n: sorted(self.timings[n])[len(self.timings[n]) // 2])
        return self.chosen

    def record(self, threads: int, seconds: float) -> None:
        if self.chosen is None:
            self.timings.setdefault(threads, []).append(seconds)
        else:
            self.steps_since_probe += 1

    @contextmanager
    def step(self) -> Iterator[int]:
        """Run one policy step under the chosen count and time it."""
        n = self.next_threads()
        if torch.get_num_threads() != n:
            torch.set_num_threads(n)
        t0 = time.perf_counter()
        yield n
        self.record(n, time.perf_counter() - t0)


@contextmanager
def restored_threads() -> Iterator[None]:
    """Whatever the block sets, torch's thread count is what it was afterwards."""
    before = torch.get_num_threads()
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


@contextmanager
def deterministic_kernels() -> Iterator[None]:
    """Run-to-run identical gradients inside the block.

    With two or more intra-op threads, the CPU backward of indexing with repeated rows (how a
    tuning epoch spreads each distinct frame's features back over its steps) accumulates with
    atomic adds in whatever order the threads arrive. Two tunes on the same labels drifted by
    1e-4 in held-out loss after 35 epochs, and a three-round people-ranked run diverged from
    there. `warn_only`: a kernel without a deterministic version (some CUDA ones) warns
    rather than failing the tune."""
    before = torch.are_deterministic_algorithms_enabled()
    before_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before, warn_only=before_warn)


__all__ = ["ThreadChooser", "deterministic_kernels", "restored_threads", "usable_cores"]
