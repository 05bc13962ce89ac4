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
    check_error: str | None = None  # the goal failed its integrity or signature check

    @property
    def failed(self) -> bool:
        return self.check_error is not None or any(v["verdict"] == "worse" for v in self.against.values())

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "ref": self.ref, "rating": self.rating, "against": self.against,
                "check_error": self.check_error, "failed": self.failed}


def head_to_head(session: dict[str, Any], mine: str, other: str) -> dict[str, Any] | None:
    """The session's decisive wins (mine, theirs) and sign test p; None for sessions stored
    before goalbank recorded them."""
    d = session.get("decisive")
    if not d:
        return None
    return {"won": d["wins"].get(mine, 0), "lost": d["wins"].get(other, 0), "draws": d["draws"],
            "sign_test_p": d["sign_test_p"]}


def is_people_ranked(bank: Any, task: str, alias: str | None) -> bool:
    try:
        return recorded_spec(bank.info(default_ref(bank, task, alias)).meta).ranking == "human"
    except Exception:  # a goal without a recorded spec is judged by the usual replay (and its errors)
        return False


def human_verdicts(bank: Any, tasks: list[str], alias: str | None,
                   trusted_keys: list[str] | None = None) -> list[HumanVerdict]:
    """The deployed version of each task against the versions its newest session compared it
    with, both ratings from that one session (ratings of different sessions are not on one
    scale). The goal is read and checked as any deployed goal is (integrity; signatures with
    `trusted_keys`)."""
    from goalbank.bank.ratings import sessions
    from goalbank.bank.signing import TrustedKeys, require_trusted
    from goalbank.errors import GoalbankError

    out = []
    for task in tasks:
        t, version = bank.resolve(default_ref(bank, task, alias))
        mine = human_ratings(bank, t).get(version)
        v = HumanVerdict(t, f"{t}:v{version}", mine)
        try:
            record = bank.get(v.ref)
            if trusted_keys:
                require_trusted(bank, record.meta, TrustedKeys.load(trusted_keys))
        except GoalbankError as e:
            v.check_error = e.message
        if mine is not None:
            session = next(s for s in sessions(bank, t) if s["session"] == mine["session"])
            for other, theirs in session["ratings"].items():
                if other != f"v{version}":
                    v.against[f"{t}:{other}"] = {**theirs, "verdict": verdict(mine, theirs),
                                                 "decisive": head_to_head(session, f"v{version}", other)}
        out.append(v)
    return out
