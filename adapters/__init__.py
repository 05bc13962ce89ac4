"""Policy-family adapters, installed as `goalbank.adapters`.

One folder per family (PEFT style), each exporting `FAMILY` (a `goalbank.registry.Family`) from
its `__init__`, which goalbank's own `goalbank.adapters` entry points name, exactly as a
third-party package's would. Shared, non-family modules live beside them: `minecraft/` and
`lerobot_envs/` (environments and task specs), `soft_prompt.py` (the VLA soft-prompt helpers)
and `option_schema.py` (environment option declarations). Importing this package, or any
family's, never imports a heavy dependency.
"""

from typing import Any


def load(family: str, **options: Any) -> Any:
    """The policy adapter of `family` ("babyai", "groot", ...), built exactly as `goalbank`
    builds it; `options` are what `-O key=value` passes on the command line (e.g.
    `checkpoint=...`, `device="cuda"`). Imports the family's dependencies only now."""
    from goalbank.registry import get_family

    return get_family(family).build_adapter(None, options)


__all__ = ["load"]
