"""The label log: every answer appended and fsync'd the moment it is given.

One JSON object per line. A label records who answered, when, and what was shown (the two
items, left to right, and the session's mode); an undo is a record of its own naming the label
it withdraws, so nothing is ever rewritten. A server killed mid-write leaves at most a partial
last line, which reading skips. `pairs()` gives what tuning reads: chosen/rejected ids.
"""

from __future__ import annotations

import json
import os
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from goalbank.errors import GoalbankError

ANSWERS = ("left", "right", "equal", "skip")


@dataclass(frozen=True)
class Label:
    id: str
    rater: str
    at: float
    left: str
    right: str
    answer: str
    mode: str  # "tune" (rollouts of one goal) or "compare" (two versions on one seed, blind)

    @property
    def winner(self) -> str | None:
        return {"left": self.left, "right": self.right}.get(self.answer)

    @property
    def loser(self) -> str | None:
        return {"left": self.right, "right": self.left}.get(self.answer)


class LabelStore:
    """Append-only, fsync'd, safe for several raters answering at once (one lock per store)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.lock = threading.Lock()  # one append at a time
        self.write_lock = threading.RLock()  # a check and its append together (add, undo)

    def rows(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        rows = []
        lines = self.path.read_text().split("\n")
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                if i == len(lines) - 1:  # the answer in flight when the server died
                    continue
                raise GoalbankError(f"{self.path}:{i + 1}: not a JSON line", hint="restore the file from a copy") from None
        return rows

    def append(self, row: dict[str, Any]) -> None:
        data = (json.dumps(row, sort_keys=True) + "\n").encode()
        with self.lock:
            self.repair_tail()
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)

    def repair_tail(self) -> None:
        """Before appending after a write cut by a kill: a last line that is a whole record only
        lacks its newline (add it: `rows` already counts it); a partial one is dropped."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            return
        with self.path.open("rb+") as f:
            f.seek(-1, os.SEEK_END)
            if f.read(1) == b"\n":
                return
            data = f.seek(0) or f.read()
            start = data.rfind(b"\n") + 1
            try:
                json.loads(data[start:])
                f.write(b"\n")
            except ValueError:
                f.seek(start)
                f.truncate()

    def add(self, rater: str, left: str, right: str, answer: str, mode: str) -> Label:
        """Record one answer; a pair this rater has judged already (two tabs, a double submit,
        a replayed request) is refused, so every rater judges a pair once."""
        if answer not in ANSWERS:
            raise GoalbankError(f"answer {answer!r} is not one of {', '.join(ANSWERS)}", hint="send left, right, equal or skip")
        with self.write_lock:
            if any(lab.rater == rater and {lab.left, lab.right} == {left, right} for lab in self.labels()):
                raise GoalbankError(f"{rater} has judged this pair already", hint="undo it first to answer again")
            label = Label(uuid.uuid4().hex, rater, time.time(), left, right, answer, mode)
            self.append({"kind": "label", **label.__dict__})
        return label

    def undo(self, rater: str) -> Label | None:
        """Withdraw `rater`'s last label that is still in force (None: nothing to undo)."""
        with self.write_lock:
            last = next((lab for lab in reversed(self.labels()) if lab.rater == rater), None)
            if last is not None:
                self.append({"kind": "undo", "target": last.id, "rater": rater, "at": time.time()})
        return last

    def labels(self) -> list[Label]:
        """The labels in force, in the order given (undone ones removed)."""
        rows = self.rows()
        undone = {r["target"] for r in rows if r.get("kind") == "undo"}
        fields = Label.__dataclass_fields__
        return [Label(**{k: r[k] for k in fields}) for r in rows if r.get("kind") == "label" and r["id"] not in undone]

    def pairs(self) -> list[tuple[str, str]]:
        """(chosen, rejected) for every label with a preference (equal and skip carry none)."""
        return [(lab.winner, lab.loser) for lab in self.labels() if lab.winner]  # type: ignore[misc]


def is_label_log(rows: list[dict[str, Any]]) -> bool:
    return bool(rows) and all("kind" in r for r in rows)
