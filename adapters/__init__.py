"""Policy-family adapters, installed as `goalbank.adapters`.

One folder per family (PEFT style), each exporting `FAMILY` (a `goalbank.registry.Family`) from
its `__init__`, which goalbank's own `goalbank.adapters` entry points name, exactly as a
third-party package's would. Shared, non-family modules live beside them: `minecraft/` and
`lerobot_envs/` (environments and task specs), `soft_prompt.py` (the VLA soft-prompt helpers)
and `option_schema.py` (environment option declarations). Importing this package, or any
family's, never imports a heavy dependency.
"""
