"""Environments spread over worker processes, for simulators that cost more than the policy."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
from collections.abc import Sequence
from typing import Any

from goalbank.pools.steps import EnvFactory, close_envs, merge_step_parts, split_slots, step_envs, step_parts
from goalbank.protocol import StepResult


def _serve(conn: Any, make_env: EnvFactory, n: int) -> None:
    """A worker's loop: hold `n` environments and answer reset/step/close requests."""
    envs = [make_env() for _ in range(n)]
    try:
        while True:
            cmd, arg = conn.recv()
            if cmd == "reset":
                slot, seed = arg
                conn.send(envs[slot].reset(seed=seed)[0])
            elif cmd == "step":
                conn.send(step_parts(step_envs(envs, arg)))
            elif cmd == "close":
                break
    finally:
        close_envs(envs)
        conn.close()


class ProcessEnvPool:
    """`num_envs` slots over `workers` processes (`make_env` must be picklable)."""

    def __init__(
        self, make_env: EnvFactory, num_envs: int, workers: int, start_method: str = "forkserver"
    ) -> None:
        ctx = mp.get_context(start_method)
        self._sizes = split_slots(num_envs, workers)
        self._slots = [(w, j) for w, k in enumerate(self._sizes) for j in range(k)]
        self._conns, self._procs = [], []
        for k in self._sizes:
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_serve, args=(child, make_env, k), daemon=True)
            p.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(p)

    @property
    def workers(self) -> int:
        """Processes stepping the envs besides this one (the thread policy reads it)."""
        return len(self._sizes)

    @property
    def num_envs(self) -> int:
        return len(self._slots)

    def reset(self, slot: int, seed: int) -> Any:
        w, j = self._slots[slot]
        self._conns[w].send(("reset", (j, seed)))
        return self._conns[w].recv()

    def step(self, actions: Sequence[Any | None]) -> StepResult:
        start = 0
        for w, k in enumerate(self._sizes):
            self._conns[w].send(("step", list(actions[start : start + k])))
            start += k
        return merge_step_parts([c.recv() for c in self._conns])

    def close(self) -> None:
        for c in self._conns:
            with contextlib.suppress(BrokenPipeError, OSError):
                c.send(("close", None))
        for p in self._procs:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
