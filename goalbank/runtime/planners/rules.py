"""A rule-based planner for the embedded default's missions: no model, no network.

A mission is split into clauses at "then", "and" and ";" ("X after you Y" puts Y first), and
each clause becomes a bank task: first by its exact words (a task's prompt, paraphrase or
canonical phrase), else by reading a verb, a colour and an object out of it, with the synonyms
users reach for ("collect the crimson crate" is pickup / red / box), and finding the task whose
spec asks for that.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from goalbank.runtime.planners.base import Plan, SubTask, TaskCatalog, normalise

VERBS = {
    "pickup": ("pick up", "collect", "grab", "get", "fetch", "take", "lift", "snatch", "bring me", "bring"),
    "goto": ("go to", "walk over to", "walk to", "walk toward", "walk towards", "walk up to", "head to", "head for",
             "move to", "approach", "go next to", "go over to"),
}
COLORS = {
    "red": ("red", "crimson", "scarlet", "ruby", "cherry"),
    "green": ("green", "emerald", "jade"),
    "blue": ("blue", "navy", "azure", "sapphire", "cobalt", "sky-coloured", "sky-colored"),
    "purple": ("purple", "violet", "lilac", "plum", "mauve", "indigo"),
    "yellow": ("yellow", "golden", "gold", "amber", "lemon"),
    "grey": ("grey", "gray", "silver", "silvery", "ash"),
}
OBJECTS = {
    "box": ("box", "cube", "crate", "chest", "carton"),
    "ball": ("ball", "sphere", "orb", "globe"),
    "key": ("key",),
}
SPLIT = re.compile(r"\s*(?:,\s*and\s+then|,\s*then|\s+and\s+then|\s+then|,\s*and|\s+and|;|,)\s+")


def clauses(mission: str) -> list[str]:
    """The mission's clauses in the order they must be done."""
    text = normalise(mission)
    parts: list[str] = []
    for part in SPLIT.split(text):
        if " after you " in part:
            first, _, before = part.partition(" after you ")
            parts += [before.strip(), first.strip()]
        elif part.strip():
            parts.append(part.strip())
    return parts


def word_in(text: str, words: tuple[str, ...]) -> bool:
    return any(re.search(rf"(?<![a-z]){re.escape(w)}(?![a-z])", text) for w in words)


def read_clause(clause: str) -> dict[str, str] | None:
    """(instr, color, obj_type) read from one clause, or None if a part is missing or ambiguous."""
    found = {}
    for key, table in (("instr", VERBS), ("color", COLORS), ("obj_type", OBJECTS)):
        hits = [name for name, words in table.items() if word_in(clause, words)]
        if key == "instr" and len(hits) > 1:  # "go to" inside "go to and pick up": take the first verb
            hits = sorted(hits, key=lambda n: min(clause.find(w) for w in table[n] if word_in(clause, (w,))))[:1]
        if len(hits) != 1:
            return None
        found[key] = hits[0]
    return found


@dataclass
class RulePlanner:
    name: str = "rules"

    def plan(self, mission: str, catalog: TaskCatalog) -> Plan:
        plan = Plan(mission=mission, planner=self.name)
        for clause in clauses(mission):
            entry = catalog.by_phrase(clause)
            if entry is None and (wanted := read_clause(clause)) is not None:
                entry = catalog.matching(**wanted)
            if entry is None:
                why = "no task in the bank asks for this" if read_clause(clause) else "not understood"
                plan.missing.append(f"{clause!r} ({why})")
                continue
            check = entry.check()
            plan.subtasks.append(SubTask(entry.task, check, clause, entry.max_steps))
        return plan
