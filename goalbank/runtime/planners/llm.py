"""A hook for a language-model planner, as JARVIS-1 plans for GROOT in the paper.

goalbank ships no model and makes no network call: the user supplies `complete`, a function
from a prompt to the model's reply (a local model, or an API client of their choosing), or on
the command line `--llm-command CMD`, a program that reads the prompt on stdin and writes the
reply on stdout. The reply must be a JSON list of task names from the catalog, in order; a name
the bank lacks becomes `Plan.missing`, and an unreadable reply is a clear error.
"""

from __future__ import annotations

import json
import shlex
import subprocess
from collections.abc import Callable
from dataclasses import dataclass

from goalbank.errors import GoalbankError
from goalbank.runtime.planners.base import Plan, SubTask, TaskCatalog

PROMPT = """You plan missions for an agent that can only run these tasks (name: how a user asks for it):
{tasks}

Mission: {mission}

Reply with only a JSON list of task names, in the order the agent must do them."""


def command_completion(command: str, timeout: float = 60.0) -> Callable[[str], str]:
    """`complete` that runs `command` (the prompt on stdin, the reply on stdout)."""

    try:
        argv = shlex.split(command)
    except ValueError as e:
        raise GoalbankError(f"cannot read --llm-command {command!r}: {e}", hint="check its quoting") from None
    if not argv:
        raise GoalbankError("--llm-command is empty", hint="name a program that prints a JSON list of task names")

    def complete(prompt: str) -> str:
        try:
            r = subprocess.run(argv, input=prompt, capture_output=True, text=True, timeout=timeout)
        except FileNotFoundError:
            raise GoalbankError(f"the planner command {argv[0]!r} was not found", hint="check --llm-command") from None
        except subprocess.TimeoutExpired:
            raise GoalbankError(f"the planner command gave no answer within {timeout:.0f} s",
                                hint="use a faster model or command") from None
        if r.returncode != 0:
            raise GoalbankError(f"the planner command exited {r.returncode}: {r.stderr.strip()[-300:]}",
                                hint="check --llm-command; it must print a JSON list of task names")
        return r.stdout

    return complete


@dataclass
class LLMPlanner:
    complete: Callable[[str], str] | None = None
    name: str = "llm"

    def prompt(self, mission: str, catalog: TaskCatalog) -> str:
        tasks = "\n".join(f"- {e.task}: {e.phrases[0] if e.phrases else ''}" for e in catalog.entries)
        return PROMPT.format(tasks=tasks, mission=mission)

    def plan(self, mission: str, catalog: TaskCatalog) -> Plan:
        if self.complete is None:
            raise GoalbankError("the llm planner has no model configured (goalbank makes no network call itself)",
                                hint="pass LLMPlanner(complete=fn), or --llm-command CMD on the command line")
        reply = self.complete(self.prompt(mission, catalog))
        start, end = reply.find("["), reply.rfind("]")
        try:
            names = json.loads(reply[start:end + 1]) if start >= 0 else None
        except json.JSONDecodeError:
            names = None
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise GoalbankError(f"the planner's reply is not a JSON list of task names: {reply.strip()[:200]!r}",
                                hint="the model must answer with e.g. [\"goto_grey_key\", \"pickup_blue_box\"]")
        plan = Plan(mission=mission, planner=self.name)
        for name in names:
            entry = catalog.by_name(name)
            if entry is None:
                plan.missing.append(f"{name!r} (no such task in the bank)")
                continue
            check = entry.check()
            plan.subtasks.append(SubTask(entry.task, check, name, entry.max_steps))
        return plan
