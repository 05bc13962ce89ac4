"""Environment options of task specs, declared once: key, type, range, default and meaning.

A built-in family's `task_options.py` lists its `[env]` keys as `EnvOption`s and checks a
merged option table with `check_options`. The standard library only: option checks run every
time a task spec is read (`goalbank tasks`), on machines without torch or the simulator.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


def _is_instance(value: Any, kind: type) -> bool:
    """TOML-friendly type check: bools are not numbers, and an int is a valid float."""
    if isinstance(value, bool):
        return kind is bool
    if kind is float:
        return isinstance(value, int | float)
    return isinstance(value, kind)


@dataclass(frozen=True)
class EnvOption:
    """One environment option: its type, the values it may take and what it does."""

    kind: type
    doc: str
    default: Any = None  # None: no default (or one the task supplies, e.g. max_steps)
    choices: tuple[Any, ...] = ()
    low: float | None = None  # inclusive bounds for numbers
    high: float | None = None

    def describe(self) -> str:
        """e.g. "int in [5, 16], default 8: side of the square room" (for docs and hints)."""
        parts = [self.kind.__name__]
        if self.choices:
            parts.append("one of " + ", ".join(map(repr, self.choices)))
        if self.low is not None or self.high is not None:
            low = "-inf" if self.low is None else f"{self.low:g}"
            high = "inf" if self.high is None else f"{self.high:g}"
            parts.append(f"in [{low}, {high}]")
        if self.default is not None:
            parts.append(f"default {self.default!r}")
        return ", ".join(parts) + f": {self.doc}"

    def problem(self, key: str, value: Any) -> str | None:
        """Why `value` is not valid for option `key`, or None."""
        if not _is_instance(value, self.kind):
            return f"option {key!r} must be {self.kind.__name__}, got {value!r}"
        if self.choices and value not in self.choices:
            return f"option {key!r} must be one of {', '.join(map(repr, self.choices))}, got {value!r}"
        if self.low is not None and value < self.low:
            return f"option {key!r} must be at least {self.low:g}, got {value!r}"
        if self.high is not None and value > self.high:
            return f"option {key!r} must be at most {self.high:g}, got {value!r}"
        return None


def check_options(schema: Mapping[str, EnvOption], options: Mapping[str, Any]) -> list[str]:
    """Problems with one option table (unknown keys, wrong types, out-of-range values)."""
    problems = []
    for key, value in options.items():
        option = schema.get(key)
        if option is None:
            problems.append(f"unknown option {key!r} (allowed: {', '.join(schema)})")
        elif (problem := option.problem(key, value)) is not None:
            problems.append(problem)
    return problems


def describe_options(schema: Mapping[str, EnvOption]) -> str:
    """One line per option, for `--help`-style listings and error hints."""
    return "\n".join(f"{key}: {option.describe()}" for key, option in schema.items())
