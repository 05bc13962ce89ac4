"""Environments stepped one after another in this process: cheap envs, tests, no start-up cost."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from goalbank.pools.steps import EnvFactory, close_envs, step_envs
from goalbank.protocol import StepResult


class SerialEnvPool:
    def __init__(self, make_env: EnvFactory, num_envs: int) -> None:
        self.envs = [make_env() for _ in range(num_envs)]

    @property
    def workers(self) -> int:
        """Processes stepping the envs besides this one (the thread policy reads it)."""
        return 0

    @property
    def num_envs(self) -> int:
        return len(self.envs)

    def reset(self, slot: int, seed: int) -> Any:
        obs, _ = self.envs[slot].reset(seed=seed)
        return obs

    def step(self, actions: Sequence[Any | None]) -> StepResult:
        return step_envs(self.envs, actions)

    def close(self) -> None:
        close_envs(self.envs)
