"""The corridor's `[env]` options: each key's type, default, range and meaning, in one place.

goalbank calls `validate_options` on every split's merged options whenever a task spec is
read, even just to list tasks, so this module uses the standard library only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Option:
    kind: type
    default: Any
    valid: Callable[[Any], bool]
    meaning: str  # says the range too, so it doubles as the error message


OPTIONS: dict[str, Option] = {
    "length": Option(int, 7, lambda v: v >= 3, "cells in the corridor, at least 3"),
    "slip": Option(float, 0.2, lambda v: 0.0 <= v <= 1.0, "chance a move goes the other way, 0 to 1"),
    "target": Option(str, "right", lambda v: v in ("left", "right"), "the end that succeeds: left or right"),
}


def validate_options(options: dict[str, Any]) -> list[str]:
    """Problems with one option table (empty when it is valid)."""
    problems = []
    for key, value in options.items():
        option = OPTIONS.get(key)
        if option is None:
            problems.append(f"unknown option {key!r} (allowed: {', '.join(OPTIONS)})")
            continue
        # TOML writes 0 for 0.0: an int is a valid float, a bool is never a number
        numeric = option.kind is float and isinstance(value, int)
        if isinstance(value, bool) or not (isinstance(value, option.kind) or numeric):
            problems.append(f"option {key!r} must be {option.kind.__name__}, got {value!r}")
        elif not option.valid(value):
            problems.append(f"option {key!r} is {value!r}; it must be {option.meaning}")
    return problems
