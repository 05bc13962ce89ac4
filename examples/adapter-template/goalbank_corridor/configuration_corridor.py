"""The policy's configuration: with the seed, it fully determines the frozen weights."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class CorridorPolicyConfig:
    type: str = "corridor-mlp"
    max_length: int = 16  # size of the one-hot position input (corridors up to this long)
    hidden: int = 16
    goal_dim: int = 4
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
