"""Composite BabyAI missions for the deployment runtime's long-horizon runs.

A mission is a chain of 1-4 sub-tasks in one room, said the way a user says it ("walk over to
the gray key, then collect the blue cube"). minigrid checks it: the level's `instrs` are
minigrid's own `BeforeInstr` / `AndInstr` over its `GoToInstr` / `PickupInstr`, in the shapes
its `SynthSeq` grammar allows (`A, then B`; `A and B, then C`; `A and B, then C and D`). The
same verifiers, one per sub-task, report in `info["subtask_status"]` (keyed "goto grey key")
whether this step completed each sub-task, which is the completion check a planner's runtime advances on. Only the last
sub-task may be a pickup: the agent can carry one object and the policy never learnt to drop it.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any

from goalbank.envs import quiet_simulator_import

with quiet_simulator_import():
    from minigrid.core.constants import COLOR_NAMES
    from minigrid.envs.babyai.core.roomgrid_level import RoomGridLevel
    from minigrid.envs.babyai.core.verifier import AndInstr, BeforeInstr, GoToInstr, ObjDesc, PickupInstr

from goalbank.adapters.babyai.task_options import OBJ_TYPES

MAX_CHAIN = 4


@dataclass(frozen=True)
class SubTaskSpec:
    """One clause of a mission: what minigrid verifies, and how the user said it."""

    instr: str  # "goto" or "pickup"
    color: str
    obj_type: str
    phrase: str = ""

    def key(self) -> str:
        """How `info["subtask_status"]` names this sub-task (the planner's check, as text)."""
        return f"{self.instr} {self.color} {self.obj_type}"

    def verifier(self) -> GoToInstr | PickupInstr:
        desc = ObjDesc(self.obj_type, self.color)
        return PickupInstr(desc, strict=False) if self.instr == "pickup" else GoToInstr(desc)


def mission_text(subtasks: list[SubTaskSpec]) -> str:
    """The user-phrased mission, in the shape its minigrid check has (see `composite`)."""
    p = [s.phrase or f"{'pick up' if s.instr == 'pickup' else 'go to'} the {s.color} {s.obj_type}" for s in subtasks]
    shapes = {1: "{0}", 2: "{0}, then {1}", 3: "{0} and {1}, then {2}", 4: "{0} and {1}, then {2} and {3}"}
    return shapes[len(p)].format(*p)


def composite(verifiers: list[Any]) -> Any:
    """minigrid's own composition of the sub-task verifiers (its SynthSeq shapes)."""
    v = verifiers
    if len(v) == 1:
        return v[0]
    if len(v) == 2:
        return BeforeInstr(v[0], v[1])
    if len(v) == 3:
        return BeforeInstr(AndInstr(v[0], v[1]), v[2])
    return BeforeInstr(AndInstr(v[0], v[1]), AndInstr(v[2], v[3]))


def check_chain(subtasks: list[SubTaskSpec]) -> None:
    if not 1 <= len(subtasks) <= MAX_CHAIN:
        raise ValueError(f"a mission has 1 to {MAX_CHAIN} sub-tasks, not {len(subtasks)}")
    if any(s.instr == "pickup" for s in subtasks[:-1]):
        raise ValueError("only the last sub-task may be a pickup: the agent carries one object and cannot drop it")
    if len({(s.color, s.obj_type) for s in subtasks}) != len(subtasks):
        raise ValueError("a mission's sub-tasks must name distinct objects")


class MissionLevel(RoomGridLevel):
    """One room holding the mission's objects and distractors; either a fixed chain of
    sub-tasks, or a chain of `chain_length` drawn per seed from `choices` (gotos first, then
    any), so that a seed alone defines the mission, as it defines the layout."""

    def __init__(self, subtasks: list[dict[str, str]] | None = None, choices: list[dict[str, str]] | None = None,
                 chain_length: int = 2, room_size: int = 8, num_dists: int = 6, max_steps: int | None = None,
                 **kwargs: Any) -> None:
        if (subtasks is None) == (choices is None):
            raise ValueError("give either subtasks (a fixed mission) or choices (one mission per seed)")
        self.fixed = [SubTaskSpec(**s) for s in subtasks] if subtasks is not None else None
        self.choices = [SubTaskSpec(**s) for s in choices] if choices is not None else []
        if self.fixed is not None:
            check_chain(self.fixed)
        self.chain_length = len(self.fixed) if self.fixed is not None else chain_length
        self.num_dists = num_dists
        self.subtasks: list[SubTaskSpec] = []
        self.subtask_verifiers: list[Any] = []
        super().__init__(num_rows=1, num_cols=1, room_size=room_size,
                         max_steps=max_steps or 64 * self.chain_length, **kwargs)

    def _gen_grid(self, width: int, height: int) -> None:
        with contextlib.redirect_stdout(io.StringIO()):  # minigrid prints rejected layouts
            super()._gen_grid(width, height)

    def draw_chain(self) -> list[SubTaskSpec]:
        gotos = [c for c in self.choices if c.instr == "goto"]
        chain: list[SubTaskSpec] = []
        while len(chain) < self.chain_length:
            pool = gotos if len(chain) < self.chain_length - 1 else self.choices
            pick = self._rand_elem(pool)
            if all((pick.color, pick.obj_type) != (c.color, c.obj_type) for c in chain):
                chain.append(pick)
        return chain

    def gen_mission(self) -> None:
        self.subtasks = list(self.fixed) if self.fixed is not None else self.draw_chain()
        self.place_agent()
        named = {(s.color, s.obj_type) for s in self.subtasks}
        for color, kind in sorted(named):
            self.add_object(0, 0, kind, color)
        placed = 0
        while placed < self.num_dists:
            color, kind = self._rand_elem(COLOR_NAMES), self._rand_elem(list(OBJ_TYPES))
            if (color, kind) in named:
                continue
            self.add_object(0, 0, kind, color)
            placed += 1
        self.check_objs_reachable()
        self.instrs = composite([s.verifier() for s in self.subtasks])
        self.subtask_verifiers = [s.verifier() for s in self.subtasks]

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = super().reset(**kwargs)
        for v in self.subtask_verifiers:
            v.reset_verifier(self)
        self.mission = mission_text(self.subtasks)
        obs["mission"] = self.mission
        info["subtasks"] = [asdict(s) for s in self.subtasks]
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        if action == self.actions.drop:  # a dropped object moved: as minigrid does for its own instrs
            for v in self.subtask_verifiers:
                self.update_objs_poss(v)
        obs["mission"] = self.mission
        info["subtask_status"] = {s.key(): v.verify(action) for s, v in zip(self.subtasks, self.subtask_verifiers,
                                                                              strict=True)}
        info["success"] = bool(reward > 0)  # minigrid's verdict on the whole mission
        return obs, reward, terminated, truncated, info


def make_mission_env(**options: Any) -> MissionLevel:
    return MissionLevel(**options)


def mission_env_factory(**options: Any) -> partial[MissionLevel]:
    """A picklable zero-argument factory (what goalbank's pools take)."""
    return partial(make_mission_env, **options)
