"""Reusing a view's per-frame features within one rollout session.

A BabyAI agent sees a 7x7 symbolic view, and a failing one sees the same views again and again
(turning on the spot, walking back). With the weights and the goal fixed, the goal-dependent
per-frame layers (conv, FiLM, conv, fc: 80% of a policy step) give the same output for the same
view, so a session computes them once per distinct view and only the GRU and the head run for
every slot. The memo lives for one `collect` call (`BabyAIAdapter.rollout_session`), so no
result can outlive a weight or goal change.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

#: Views kept before the memo starts again (each 128 floats: ~100 MiB at the limit).
MAX_VIEWS = 200_000


@dataclass
class ViewMemo:
    """Per-frame features by view, for one goal and one set of weights."""

    goal: torch.Tensor
    #: a faster `encode` for this session's weights (LookupEncoder), or None for the policy's own
    encoder: Any = None
    max_views: int = MAX_VIEWS
    rows: dict[bytes, torch.Tensor] = field(default_factory=dict)
    hits: int = 0
    misses: int = 0

    def check_goal(self, goal: torch.Tensor) -> None:
        if goal is not self.goal and not torch.equal(goal, self.goal):
            raise ValueError("a rollout session's goal changed inside the session")

    def features(self, image: np.ndarray, direction: np.ndarray,
                 compute: Callable[[np.ndarray, np.ndarray], torch.Tensor]) -> torch.Tensor:
        """(B, H) features for a batch of views, running `compute` on the unseen ones only."""
        keys = [image[i].tobytes() + direction[i].tobytes() for i in range(image.shape[0])]
        found = [self.rows.get(k) for k in keys]
        missing = [i for i, f in enumerate(found) if f is None]
        self.hits += len(keys) - len(missing)
        self.misses += len(missing)
        if missing:
            if len(self.rows) + len(missing) > self.max_views:
                self.rows.clear()
            fresh = compute(image[missing], direction[missing])
            for j, i in enumerate(missing):
                found[i] = self.rows[keys[i]] = fresh[j]
        return torch.stack(found)  # type: ignore[arg-type]
