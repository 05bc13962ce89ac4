"""The planner protocol and what it plans over: the bank's tasks, as their specs describe them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from goalbank.bank.store import GoalBank
from goalbank.errors import GoalbankError

CHECK_KEYS = ("instr", "color", "obj_type")


@dataclass(frozen=True)
class SubTask:
    """A bank task to run, and the completion check the environment evaluates for it."""

    task: str
    check: dict[str, Any]  # the task spec's [env] keys that define it (BabyAI: instr, color, obj_type)
    phrase: str = ""  # the mission's words it came from
    timeout: int = 64  # steps before the sub-task counts as timed out (the task's max_steps)


@dataclass
class Plan:
    mission: str
    subtasks: list[SubTask] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)  # clauses no bank task serves (the plan cannot run)
    planner: str = ""

    @property
    def runnable(self) -> bool:
        return bool(self.subtasks) and not self.missing

    def to_dict(self) -> dict[str, Any]:
        return {"mission": self.mission, "planner": self.planner, "missing": self.missing,
                "subtasks": [{"task": s.task, "phrase": s.phrase, "check": s.check, "timeout": s.timeout}
                             for s in self.subtasks]}


@dataclass(frozen=True)
class CatalogEntry:
    task: str
    phrases: tuple[str, ...]  # prompt, paraphrases, canonical phrase
    env: dict[str, Any]
    max_steps: int
    family: str

    def check(self) -> dict[str, Any]:
        """The completion check a mission environment evaluates for this task: the [env] keys
        that name what to do with which object (BabyAI: instr, color, obj_type)."""
        return {k: self.env[k] for k in CHECK_KEYS if k in self.env}


@dataclass
class TaskCatalog:
    """The tasks a bank can serve, described by the spec recorded with the version it serves."""

    entries: list[CatalogEntry]

    @classmethod
    def from_bank(cls, bank: GoalBank, alias: str | None = "prod", family: str | None = None) -> TaskCatalog:
        from goalbank.evaluate import recorded_spec

        entries = []
        for task in bank.tasks():
            ref = f"{task}@{alias}" if alias and alias in bank.aliases(task) else task
            try:
                spec = recorded_spec(bank.info(ref).meta)
            except GoalbankError:
                continue  # a goal stored without its spec cannot be planned with
            if family is not None and spec.family != family:
                continue
            prompt = spec.prompt
            phrases = [prompt.get("text", ""), *prompt.get("paraphrases", []), spec.canonical_prompt or ""]
            entries.append(CatalogEntry(task, tuple(p for p in phrases if p), dict(spec.env), spec.max_steps,
                                        spec.family))
        return cls(entries)

    def names(self) -> list[str]:
        return [e.task for e in self.entries]

    def by_name(self, task: str) -> CatalogEntry | None:
        return next((e for e in self.entries if e.task == task), None)

    def matching(self, **env: Any) -> CatalogEntry | None:
        """The task whose [env] has these values (e.g. instr="goto", color="grey", obj_type="key")."""
        return next((e for e in self.entries if all(e.env.get(k) == v for k, v in env.items())), None)

    def by_phrase(self, phrase: str) -> CatalogEntry | None:
        key = normalise(phrase)
        return next((e for e in self.entries if key in {normalise(p) for p in e.phrases}), None)


def normalise(text: str) -> str:
    return " ".join(text.lower().replace("gray", "grey").split()).strip(" .!")


class Planner(Protocol):
    name: str

    def plan(self, mission: str, catalog: TaskCatalog) -> Plan:
        """The sub-tasks for `mission`, in order, each a task of `catalog`."""
        ...
