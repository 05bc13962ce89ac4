"""Policy-family adapters, installed as `goalbank.adapters`.

One folder per family (PEFT style), each exporting `FAMILY` (a `goalbank.registry.Family`) from
its `__init__`, which goalbank's own `goalbank.adapters` entry points name, exactly as a
third-party package's would. Shared, non-family modules live beside them: `minecraft/` and
`lerobot_envs/` (environments and task specs), `soft_prompt.py` (the VLA soft-prompt helpers)
and `option_schema.py` (environment option declarations). Importing this package, or any
family's, never imports a heavy dependency.
"""

from typing import Any


def load(family: str, task: Any = None, **options: Any) -> Any:
    """The policy adapter of `family` ("babyai", "groot", ...), built as `goalbank` builds it;
    `options` are what `-O key=value` passes on the command line (e.g. `checkpoint=...`,
    `device="cuda"`), `task` a task name or spec for families whose build depends on it.
    A missing extra is a clear error naming what to install; dependencies load only now."""
    from goalbank.registry import get_family
    from goalbank.tasks import load_task

    fam = get_family(family)
    fam.require()
    spec = load_task(task) if isinstance(task, str) else task
    return fam.build_adapter(spec, options)


__all__ = ["load"]
