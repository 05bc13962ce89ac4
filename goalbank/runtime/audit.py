"""The runtime's audit trail: which exact goal versions served each episode, and what happened.

One JSON object per line (episodes and events), appended as they end, so a fleet operator can
ask "which episodes did obsidian:v3 serve, and how did they go" with `jq` or `AuditLog.read`.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class EpisodeRecord:
    """One episode: the versions that served it, from which step, and its outcome."""

    episode: int
    slot: int
    seed: int | None
    started: float
    served: list[tuple[str, int]] = field(default_factory=list)  # (exact ref, first step)
    ended: float | None = None
    steps: int = 0
    success: bool | None = None
    ret: float | None = None
    outcome: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def switch(self, ref: str, step: int) -> None:
        if not self.served or self.served[-1][0] != ref:
            self.served.append((ref, step))

    def close(self, *, steps: int, success: bool | None, ret: float | None, outcome: str,
              **extra: Any) -> EpisodeRecord:
        self.ended, self.steps, self.success, self.ret, self.outcome = time.time(), steps, success, ret, outcome
        self.extra.update(extra)
        return self

    @property
    def versions(self) -> list[str]:
        return [ref for ref, _ in self.served]

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "episode", **asdict(self), "served": [{"ref": r, "from_step": s} for r, s in self.served]}


class AuditLog:
    """Episodes and events in memory, and appended to `path` (JSON lines) when given."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        self.episodes: list[EpisodeRecord] = []
        self.events: list[dict[str, Any]] = []
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, row: dict[str, Any]) -> None:
        if self.path is None:
            return
        with self.path.open("ab+") as f:
            end = f.seek(0, 2)
            cut = False
            if end > 0:  # a line cut by a crash is closed before the next row
                f.seek(end - 1)
                cut = f.read(1) != b"\n"
            f.write((b"\n" if cut else b"") + (json.dumps(row, default=str) + "\n").encode())

    def append(self, record: EpisodeRecord) -> None:
        self.episodes.append(record)
        self.write(record.to_dict())

    def event(self, kind: str, **fields: Any) -> None:
        row = {"kind": kind, "at": time.time(), **fields}
        self.events.append(row)
        self.write(row)

    def served_by(self, ref: str) -> list[EpisodeRecord]:
        """The episodes `ref` (an exact version) served, wholly or in part."""
        return [e for e in self.episodes if ref in e.versions]

    @staticmethod
    def read(path: Path) -> list[dict[str, Any]]:
        """Every row; a line cut by a crash (at the end, or before a later row) is skipped."""
        rows = []
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return rows
