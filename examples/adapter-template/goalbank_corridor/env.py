"""A 1-D corridor: the agent starts near the middle and must reach the target end; the other
end fails the episode at once (short failures keep summed log-probs comparable)."""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from goalbank_corridor.task_options import OPTIONS

MOVES = {0: -1, 1: 1, 2: 0}  # action -> step: left, right, stay


class Corridor:
    """gymnasium's single-env API: `reset(seed=)` -> (obs, info), `step(a)` -> 5-tuple."""

    def __init__(
        self,
        length: int = OPTIONS["length"].default,
        slip: float = OPTIONS["slip"].default,
        target: str = OPTIONS["target"].default,
    ) -> None:
        self.length, self.slip, self.target = length, slip, target
        self.rng = np.random.default_rng(0)
        self.pos = length // 2

    def reset(self, *, seed: int | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        self.rng = np.random.default_rng(seed)  # the seed alone defines the episode
        self.pos = self.length // 2 + int(self.rng.integers(-1, 2))
        return {"pos": self.pos}, {}

    def step(self, action: int) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        move = MOVES[int(action)]
        if self.rng.random() < self.slip:
            move = -move
        self.pos = min(max(self.pos + move, 0), self.length - 1)
        goal_end = self.length - 1 if self.target == "right" else 0
        success = self.pos == goal_end
        failed = self.pos == self.length - 1 - goal_end
        return {"pos": self.pos}, float(success), success or failed, False, {"success": success}


def env_factory(spec: Any, options: dict[str, Any]) -> partial[Corridor]:
    """A picklable zero-argument factory, so worker processes can build the env too."""
    return partial(Corridor, **options)
