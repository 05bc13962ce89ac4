"""goalbank: versioned per-task latent goals for frozen goal-conditioned policies.

`import goalbank` is cheap: torch and every adapter's dependencies load only when used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0.dev0"

_LAZY = {
    "GoalBank": "goalbank.bank.store",
    "GoalRecord": "goalbank.bank.store",
    "GoalInfo": "goalbank.bank.store",
    "file_prompt": "goalbank.bank.store",
    "default_home": "goalbank.bank.store",
    "GoalMeta": "goalbank.bank.format",
    "load": "goalbank.deploy",
    "run_episode": "goalbank.episode",
    "load_policy": "goalbank.episode",
}

if TYPE_CHECKING:
    from goalbank.bank.format import GoalMeta
    from goalbank.bank.store import GoalBank, GoalInfo, GoalRecord, default_home, file_prompt
    from goalbank.deploy import load
    from goalbank.episode import load_policy, run_episode


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'goalbank' has no attribute {name!r}")


__all__ = [
    "GoalBank",
    "GoalInfo",
    "GoalMeta",
    "GoalRecord",
    "__version__",
    "default_home",
    "file_prompt",
    "load",
    "load_policy",
    "run_episode",
]
