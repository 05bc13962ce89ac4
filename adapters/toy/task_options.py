"""The toy corridor's `[env]` options: every key, its type, range and default, in one place.

Read whenever a toy task spec is loaded, so it imports neither torch nor numpy.
"""

from __future__ import annotations

from typing import Any

from goalbank.adapters.option_schema import EnvOption, check_options

TARGETS = ("right", "left")

OPTIONS: dict[str, EnvOption] = {
    "length": EnvOption(int, "number of cells; the agent starts next to the middle one", default=9, low=3),
    "slip": EnvOption(float, "probability that a move goes the other way", default=0.1, low=0.0, high=1.0),
    "target": EnvOption(
        str, "the end that succeeds; reaching the other one fails the episode", "right", TARGETS
    ),
}


def validate_options(options: dict[str, Any]) -> list[str]:
    """Problems with one merged option table (empty when valid): the family's `validate_env`."""
    return check_options(OPTIONS, options)
