"""`goalbank eval` for people-ranked tasks: their stored ratings, not a replayed reward.

A people-ranked task has no reward to replay, so its evaluation is the newest blind comparison
(`goalbank label TASK --compare A --compare B`) stored in the bank. The verdict rule
(goalbank.bank.ratings.verdict): the deployed version is `better` (or `worse`) than a version it
was compared with when its mu differs by more than twice the combined sigma; `worse` fails the
gate, as a regression does. A deployed version no session has rated is reported as such.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from goalbank.bank.ratings import human_ratings, verdict
from goalbank.evaluate import default_ref, recorded_spec


@dataclass
class HumanVerdict:
    task: str
    ref: str
    rating: dict[str, Any] | None
    against: dict[str, dict[str, Any]] = field(default_factory=dict)  # other version -> its rating and verdict

    @property
    def failed(self) -> bool:
        return any(v["verdict"] == "worse" for v in self.against.values())

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "ref": self.ref, "rating": self.rating, "against": self.against,
                "failed": self.failed}


def is_people_ranked(bank: Any, task: str, alias: str | None) -> bool:
    try:
        return recorded_spec(bank.info(default_ref(bank, task, alias)).meta).ranking == "human"
    except Exception:  # a goal without a recorded spec is judged by the usual replay (and its errors)
        return False


def human_verdicts(bank: Any, tasks: list[str], alias: str | None) -> list[HumanVerdict]:
    out = []
    for task in tasks:
        t, version = bank.resolve(default_ref(bank, task, alias))
        ratings = human_ratings(bank, t)
        mine = ratings.get(version)
        v = HumanVerdict(t, f"{t}:v{version}", mine)
        if mine is not None:
            for other in mine["against"]:
                theirs = ratings.get(int(other[1:]))
                if theirs is not None:
                    v.against[f"{t}:{other}"] = {**theirs, "verdict": verdict(mine, theirs)}
        out.append(v)
    return out
