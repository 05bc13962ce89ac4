"""Hidden criteria for the people-ranked BabyAI task: what the scripted rater judges by.

Nothing here is a reward: tuning never sees these numbers, only the rater's answers. The rater
stands in for a person who watches the replay and prefers episodes that reach the target and,
between those, routes that keep clear of the walls.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def positions(traj: Any, spec: Any, adapter: Any) -> list[tuple[int, int]]:
    """The agent's cell at every step, by replaying the episode (seed and actions)."""
    from goalbank.labelling.media import replay_episode

    return replay_episode(traj, spec, adapter, lambda env: tuple(int(c) for c in env.unwrapped.agent_pos))


def wall_clearance(traj: Any, spec: Any, adapter: Any) -> float:
    """Mean number of free cells between the agent and the nearest wall over the episode."""
    size = int({**spec.env, **spec.split(traj.scenario if traj.scenario in spec.eval else "train").options}
               .get("room_size", 8))
    cells = positions(traj, spec, adapter)
    return float(np.mean([min(x, y, size - 1 - x, size - 1 - y) - 1 for x, y in cells]))


def judged(traj: Any, spec: Any, adapter: Any) -> float:
    """What the scripted rater prefers: success first, then clearance (0-2.5 in an 8x8 room)."""
    return (10.0 if traj.success else 0.0) + wall_clearance(traj, spec, adapter)
