"""A 1-D corridor: start in the middle, reach the target end (right by default). The other end
ends the episode as a failure (strict termination keeps failures short, as the PGT pitfalls
advise)."""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np


class Corridor:
    def __init__(self, length: int = 9, slip: float = 0.1, target: str = "right") -> None:
        self.length = length
        self.slip = slip
        self.target = target
        self.rng = np.random.default_rng(0)
        self.pos = length // 2

    def _obs(self) -> dict[str, Any]:
        return {"pos": self.pos, "length": self.length}

    def reset(self, *, seed: int | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        self.rng = np.random.default_rng(seed)
        self.pos = self.length // 2 + int(self.rng.integers(-1, 2))
        return self._obs(), {}

    def step(self, action: int) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        move = {0: -1, 1: 1, 2: 0}[int(action)]
        if self.rng.random() < self.slip:
            move = -move
        self.pos = min(max(self.pos + move, 0), self.length - 1)
        goal_end, other_end = (self.length - 1, 0) if self.target == "right" else (0, self.length - 1)
        success = self.pos == goal_end
        failed = self.pos == other_end
        return self._obs(), float(success), success or failed, False, {"success": success}


def env_factory(spec: Any, options: dict[str, Any]) -> partial[Corridor]:
    """A picklable factory, so process workers can build the env too (the options were checked
    by `task_options.validate_options` when the spec was read)."""
    return partial(Corridor, **options)
