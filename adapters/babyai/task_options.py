"""BabyAI's `[env]` options: every key, its type, range and default, in one place.

Read whenever a BabyAI task spec is loaded (`goalbank tasks` on a machine without the babyai
extra included), so it imports neither torch nor minigrid; `env.py` builds the level from
these names.
"""

from __future__ import annotations

from typing import Any

from goalbank.adapters.option_schema import EnvOption, check_options

#: minigrid's COLOR_NAMES, in its order (a test checks they agree)
COLORS = ("blue", "green", "grey", "purple", "red", "yellow")
OBJ_TYPES = ("ball", "box", "key")
INSTRS = ("pickup", "goto")
#: distractors are placed by rejection sampling; past about 40% of the room's free cells (and
#: past 20 in large rooms) minigrid takes minutes, or forever, to find a layout it accepts
MAX_DISTRACTORS = 20
MAX_DISTRACTOR_SHARE = 0.4

OPTIONS: dict[str, EnvOption] = {
    "instr": EnvOption(str, "pickup: pick the target up; goto: stand next to it", "pickup", INSTRS),
    "color": EnvOption(str, "the target's colour", "blue", COLORS),
    "obj_type": EnvOption(str, "the target's kind", "box", OBJ_TYPES),
    "room_size": EnvOption(int, "side of the square room, walls included", 8, low=5, high=16),
    "num_dists": EnvOption(
        int,
        f"distractor objects, none identical to the target (at most {MAX_DISTRACTOR_SHARE:.0%} of "
        "the room's free cells)",
        8,
        low=0,
        high=MAX_DISTRACTORS,
    ),
    "strict": EnvOption(bool, "a wrong pickup ends the episode as a failure", True),
    "max_steps": EnvOption(int, "BabyAI's own step limit (default: the task's max_steps)", low=1),
}


def max_distractors(room_size: int) -> int:
    """The most distractors a room of this size takes (free cells exclude the walls)."""
    return min(MAX_DISTRACTORS, int((room_size - 2) ** 2 * MAX_DISTRACTOR_SHARE))


def validate_options(options: dict[str, Any]) -> list[str]:
    """Problems with one merged option table (empty when valid): the family's `validate_env`."""
    problems = check_options(OPTIONS, options)
    if problems:
        return problems
    room = options.get("room_size", OPTIONS["room_size"].default)
    dists = options.get("num_dists", OPTIONS["num_dists"].default)
    if dists > max_distractors(room):
        problems.append(
            f"num_dists {dists} is too many for room_size {room} (at most {max_distractors(room)})"
        )
    return problems
