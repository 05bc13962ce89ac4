"""A goalbank adapter family as a plug-in: a 1-D corridor and a tiny frozen policy.

goalbank finds this package through the `goalbank.adapters` entry point in pyproject.toml,
which names `FAMILY`. Importing the package must stay cheap (`goalbank adapters` and
`goalbank tasks` import every family's package): `FAMILY` names its code as "module:attribute"
strings, so torch and the environment load only when a task actually runs.
"""

from goalbank.registry import Family

FAMILY = Family(
    name="corridor",  # the entry point's name, the `family` of its task specs, the adapter's name
    description="Template plug-in: a 1-D corridor and a tiny frozen feed-forward policy.",
    adapter="goalbank_corridor.adapter:load_adapter",  # (spec, **options) -> PolicyAdapter
    env="goalbank_corridor.env:env_factory",  # (spec, options) -> picklable zero-arg env factory
    tasks_package="goalbank_corridor",  # its tasks/*.toml are listed by `goalbank tasks`
    requires=("torch", "numpy"),  # importable modules the family needs (checked before running)
    weights="none (a deterministic function of the config)",
    # runs whenever a task spec is read: must import neither torch nor the environment
    validate_env="goalbank_corridor.task_options:validate_options",
)
