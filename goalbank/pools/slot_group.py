"""A subset of a pool's slots, stepped on its own: two groups of one in-process pool let the
policy act for one group while the other's environments step (goalbank.rollout)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from goalbank.protocol import StepResult


class SlotGroup:
    """Slots `slots` of `pool`, renumbered 0..k-1; the pool's other slots are left alone."""

    def __init__(self, pool: Any, slots: Sequence[int]) -> None:
        self.pool, self.slots = pool, list(slots)

    @property
    def workers(self) -> int:
        return getattr(self.pool, "workers", 0)

    @property
    def num_envs(self) -> int:
        return len(self.slots)

    def reset(self, slot: int, seed: int) -> Any:
        return self.pool.reset(self.slots[slot], seed)

    def step(self, actions: Sequence[Any | None]) -> StepResult:
        full: list[Any | None] = [None] * self.pool.num_envs
        for slot, action in zip(self.slots, actions, strict=True):
            full[slot] = action
        r = self.pool.step(full)
        return StepResult(obs=[r.obs[s] for s in self.slots], rewards=r.rewards[self.slots],
                          terminated=r.terminated[self.slots], truncated=r.truncated[self.slots],
                          infos=[r.infos[s] for s in self.slots])

    def close(self) -> None:  # the pool belongs to its owner
        pass


__all__ = ["SlotGroup"]
