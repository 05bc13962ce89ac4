"""BabyAI environments for the embedded default: one room, a named target, distractors.

`TargetLevel` is a real minigrid `RoomGridLevel` whose mission is in BabyAI's grammar ("pick up
the blue box", "go to the red ball"). With `strict=True` a wrong pickup ends the episode as a
failure, so failed episodes are short and informative (PGT pitfalls, #3). The options a task
spec may set, with their ranges, are in `task_options.py`.
"""

from __future__ import annotations

import contextlib
import io
from functools import partial
from typing import Any

from goalbank.adapters.babyai.task_options import INSTRS, OBJ_TYPES

from goalbank.envs import quiet_simulator_import

with quiet_simulator_import():
    from minigrid.core.constants import COLOR_NAMES
    from minigrid.envs.babyai.core.roomgrid_level import RoomGridLevel
    from minigrid.envs.babyai.core.verifier import GoToInstr, ObjDesc, PickupInstr


class TargetLevel(RoomGridLevel):
    """A single room holding the target object and `num_dists` distractors (none identical to it)."""

    def __init__(
        self,
        instr: str = "pickup",
        color: str = "blue",
        obj_type: str = "box",
        room_size: int = 8,
        num_dists: int = 8,
        strict: bool = True,
        max_steps: int | None = 64,
        **kwargs: Any,
    ) -> None:
        self.instr, self.target_color, self.target_type = instr, color, obj_type
        self.num_dists, self.strict = num_dists, strict
        super().__init__(num_rows=1, num_cols=1, room_size=room_size, max_steps=max_steps, **kwargs)

    def _gen_grid(self, width: int, height: int) -> None:
        # minigrid prints a line for every rejected layout; keep rollouts' output readable
        with contextlib.redirect_stdout(io.StringIO()):
            super()._gen_grid(width, height)

    def gen_mission(self) -> None:
        self.place_agent()
        self.add_object(0, 0, self.target_type, self.target_color)
        placed = 0
        while placed < self.num_dists:
            color, kind = self._rand_elem(COLOR_NAMES), self._rand_elem(list(OBJ_TYPES))
            if (color, kind) == (self.target_color, self.target_type):
                continue
            self.add_object(0, 0, kind, color)
            placed += 1
        self.check_objs_reachable()
        desc = ObjDesc(self.target_type, self.target_color)
        self.instrs = PickupInstr(desc, strict=self.strict) if self.instr == "pickup" else GoToInstr(desc)


class RandomLevel(TargetLevel):
    """Pretraining mix: random instruction type, target, room size and distractor count per seed."""

    def __init__(
        self, room_sizes: tuple[int, ...] = (6, 7, 8), dists: tuple[int, int] = (2, 8), **kwargs: Any
    ) -> None:
        self.room_sizes, self.dists = room_sizes, dists
        super().__init__(room_size=max(room_sizes), **kwargs)

    def gen_mission(self) -> None:
        self.instr = self._rand_elem(list(INSTRS))
        self.target_color = self._rand_elem(COLOR_NAMES)
        self.target_type = self._rand_elem(list(OBJ_TYPES))
        self.num_dists = self._rand_int(self.dists[0], self.dists[1] + 1)
        super().gen_mission()


def make_env(**options: Any) -> TargetLevel:
    return TargetLevel(**options)


def env_factory(spec: Any, options: dict[str, Any]) -> partial[TargetLevel]:
    """A picklable factory; the task's max_steps bounds BabyAI's own limit too."""
    opts = dict(options)
    if spec is not None:
        opts.setdefault("max_steps", spec.max_steps)
    return partial(make_env, **opts)
