"""Resumable units of work: each finished cell is a JSON file, so a rerun redoes nothing.

A cell is one (experiment, task, seed, method, hyperparameters) run. Its key names its inputs
and the protocol's digest, so changing the budget never reads a stale result.

Several workers may share one folder (`goalbank reproduce` started twice, or on machines that
share it): a worker claims a cell with a non-blocking `flock` on `<cell>.lock` before computing
it, and a cell another worker holds raises `CellBusy`, so the caller can turn to other work. The
kernel drops a dead worker's lock, so a crash never leaves a cell claimed forever.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from goalbank.fileio import read_json, stable_digest, write_json


class CellBusy(Exception):
    """Another worker is computing this cell now."""

    def __init__(self, name: str) -> None:
        super().__init__(f"another worker is computing {name}")
        self.name = name


@contextlib.contextmanager
def claimed(lock: Path, wait: bool = False) -> Iterator[None]:
    """Hold `lock` exclusively for the block; if another process holds it, wait for it (`wait`)
    or raise CellBusy at once."""
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CellBusy(lock.stem) from None
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


class CellStore:
    def __init__(self, root: Path, protocol: dict[str, Any]) -> None:
        self.root = root
        self.protocol = stable_digest(protocol)
        self.computed: list[str] = []  # keys computed by this process (the rest were read back)
        self.used: set[Path] = set()  # every cell got since the last `track()`
        self.seconds: dict[Path, float | None] = {}  # each cell's recorded time, as it was got

    def path(self, *key: Any) -> Path:
        name = "-".join(str(k).replace("/", "_").replace(" ", "_") for k in key)
        return self.root / self.protocol / f"{name}.json"

    def get(self, key: tuple[Any, ...], compute: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        path = self.path(*key)
        self.used.add(path)
        if not path.exists():
            with claimed(path.with_suffix(".lock")):
                if not path.exists():  # another worker may have finished it while we looked
                    write_json(path, compute())
                    self.computed.append(path.stem)
        value = read_json(path)  # the same types on every path (lists, not arrays)
        self.seconds[path] = value.get("seconds")
        return value

    def track(self) -> None:
        """Start a new record of the cells got (one experiment's)."""
        self.used = set()

    def compute(self, paths: set[Path] | None = None) -> tuple[int, float]:
        """How many finished runs (of `paths`, default all) record their time, and their seconds
        summed: what they cost over every session that resumed the folder (a report's wall time
        per experiment is only its last attempt's, where read-back runs cost nothing)."""
        files = sorted(paths) if paths is not None else sorted((self.root / self.protocol).glob("*.json"))
        for f in files:  # cells another worker wrote since: read once
            if f not in self.seconds and f.exists():
                self.seconds[f] = read_json(f).get("seconds")
        timed = [s for f in files if (s := self.seconds.get(f)) is not None]
        return len(timed), float(sum(timed))


def values_list(values: np.ndarray) -> list[float]:
    """Per-episode results as stored in a cell (paired statistics are computed from them later)."""
    return [round(float(v), 6) for v in values]


__all__ = ["CellBusy", "CellStore", "claimed", "values_list"]
