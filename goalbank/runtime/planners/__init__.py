"""Planners: a mission in words -> a sequence of sub-tasks the bank can serve.

One module per planner (as PEFT keeps one folder per method), registered by name in
`PLANNERS`: `rules` (the embedded default's grammar, no model) and `llm` (a hook for a
JARVIS-1-style language-model planner; it calls nothing unless the user supplies a completion
function or command). Every planner returns a `Plan`; a clause it cannot map to a bank task is
listed in `Plan.missing`, so the runtime reports it instead of crashing.
"""

from __future__ import annotations

from goalbank.runtime.planners.base import CatalogEntry, Plan, Planner, SubTask, TaskCatalog
from goalbank.runtime.planners.llm import LLMPlanner
from goalbank.runtime.planners.rules import RulePlanner

PLANNERS: dict[str, type[Planner]] = {"rules": RulePlanner, "llm": LLMPlanner}


def get_planner(name: str, **options: object) -> Planner:
    from goalbank.errors import GoalbankError

    if name not in PLANNERS:
        raise GoalbankError(f"unknown planner {name!r}", hint=f"choose one of: {', '.join(PLANNERS)}")
    return PLANNERS[name](**options)  # type: ignore[arg-type]


__all__ = ["PLANNERS", "CatalogEntry", "LLMPlanner", "Plan", "Planner", "RulePlanner", "SubTask", "TaskCatalog",
           "get_planner"]
