"""Environments in Ray actors, as in MineStudio's own inference (one Java process per Minecraft).

Each actor holds a group of environments and steps them together; the pool sends every actor
its slice of the batch and waits for all of them, so an episode's trajectory is the same as
in-process or in worker processes (the per-episode RNGs live with the policy, not the envs).
Works against a local Ray (started on demand) or a cluster joined with `ray.init(address=...)`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from goalbank.errors import MissingDependencyError
from goalbank.pools.steps import (
    EnvFactory,
    StepParts,
    close_envs,
    merge_step_parts,
    split_slots,
    step_envs,
    step_parts,
)
from goalbank.protocol import StepResult


class EnvGroup:
    """One actor's environments (a plain class; wrapped with ray.remote when the pool starts)."""

    def __init__(self, make_env: EnvFactory, n: int) -> None:
        self.envs = [make_env() for _ in range(n)]

    def reset(self, slot: int, seed: int) -> Any:
        return self.envs[slot].reset(seed=seed)[0]

    def step(self, actions: list[Any]) -> StepParts:
        return step_parts(step_envs(self.envs, actions))

    def close(self) -> None:
        close_envs(self.envs)


class RayEnvPool:
    """`num_envs` slots over `workers` Ray actors (each reserving `num_cpus` CPUs)."""

    def __init__(self, make_env: EnvFactory, num_envs: int, workers: int, num_cpus: float = 1.0) -> None:
        try:
            import ray
        except ImportError:
            raise MissingDependencyError(
                "the Ray pool needs ray, which is not installed", hint="pip install 'goalbank[ray]'"
            ) from None
        self._ray = ray
        if not ray.is_initialized():
            ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False)
        self._sizes = split_slots(num_envs, workers)
        self._slots = [(w, j) for w, k in enumerate(self._sizes) for j in range(k)]
        actor = ray.remote(num_cpus=num_cpus)(EnvGroup)
        self._actors = [actor.remote(make_env, k) for k in self._sizes]

    @property
    def workers(self) -> int:
        """Processes stepping the envs besides this one (the thread policy reads it)."""
        return len(self._sizes)

    @property
    def num_envs(self) -> int:
        return len(self._slots)

    def reset(self, slot: int, seed: int) -> Any:
        w, j = self._slots[slot]
        return self._ray.get(self._actors[w].reset.remote(j, seed))

    def step(self, actions: Sequence[Any | None]) -> StepResult:
        futures, start = [], 0
        for actor, k in zip(self._actors, self._sizes, strict=True):
            futures.append(actor.step.remote(list(actions[start : start + k])))
            start += k
        return merge_step_parts(self._ray.get(futures))

    def close(self) -> None:
        for a in self._actors:
            try:
                self._ray.get(a.close.remote())
            finally:
                self._ray.kill(a)
        self._actors = []
