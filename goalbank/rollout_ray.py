"""A Ray-backed EnvPool: environments live in Ray actors, as in MineStudio's own inference.

Each actor holds a group of environments (Minecraft instances are heavy: one Java process
each) and steps them together; the pool sends every actor its slice of the batch and waits for
all of them, so an episode's trajectory is the same as in-process or in worker processes (the
per-episode RNGs live with the policy, not the environments). Works against a local Ray
(started on demand) or a cluster the caller has already joined with `ray.init(address=...)`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from goalbank.errors import MissingDependencyError
from goalbank.protocol import StepResult
from goalbank.rollout import _step_all, merge_steps

EnvFactory = Any


class _EnvGroup:
    """One actor's environments (plain class; wrapped with ray.remote at pool creation)."""

    def __init__(self, make_env: EnvFactory, n: int) -> None:
        self.envs = [make_env() for _ in range(n)]

    def reset(self, slot: int, seed: int) -> Any:
        return self.envs[slot].reset(seed=seed)[0]

    def step(self, actions: list[Any]) -> tuple[list[Any], np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        r = _step_all(self.envs, actions)
        return r.obs, r.rewards, r.terminated, r.truncated, r.infos

    def close(self) -> None:
        for e in self.envs:
            getattr(e, "close", lambda: None)()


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
        workers = max(1, min(workers, num_envs))
        self._sizes = [num_envs // workers + (1 if i < num_envs % workers else 0) for i in range(workers)]
        self._slots = [(w, j) for w, k in enumerate(self._sizes) for j in range(k)]
        actor = ray.remote(num_cpus=num_cpus)(_EnvGroup)
        self._actors = [actor.remote(make_env, k) for k in self._sizes]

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
        return merge_steps(self._ray.get(futures))

    def close(self) -> None:
        for a in self._actors:
            try:
                self._ray.get(a.close.remote())
            finally:
                self._ray.kill(a)
        self._actors = []
