"""The worked-example family: a corridor and a small frozen recurrent policy (docs/adapters.md).

Small enough to read in one sitting, real enough to exercise every part of the protocol:
recurrent state, per-episode sampling RNGs, exact log-probs and the goal-independent cache.
It also has a *known best goal*, which makes the tuner testable.

`FAMILY` is what the `goalbank.adapters` entry point `toy` resolves to; importing this package
imports nothing heavy (the adapter and env modules load when used).
"""

from goalbank.registry import Family

FAMILY = Family(
    name="toy",
    description="Worked example: a 1-D corridor and a small frozen goal-conditioned policy (docs/adapters.md).",
    adapter="goalbank.adapters.toy.adapter:load_adapter",
    env="goalbank.adapters.toy.env:env_factory",
    tasks_package="goalbank.adapters.toy",
    validate_env="goalbank.adapters.toy.task_options:validate_options",
)
