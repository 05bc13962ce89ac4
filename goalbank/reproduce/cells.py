"""Resumable units of work: each finished cell is a JSON file, so a rerun redoes nothing.

A cell is one (experiment, task, seed, method, hyperparameters) run. Its key names its inputs
and the protocol's digest, so changing the budget never reads a stale result.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from goalbank.fileio import read_json, stable_digest, write_json


class CellStore:
    def __init__(self, root: Path, protocol: dict[str, Any]) -> None:
        self.root = root
        self.protocol = stable_digest(protocol)
        self.computed: list[str] = []  # keys computed by this process (the rest were read back)

    def path(self, *key: Any) -> Path:
        name = "-".join(str(k).replace("/", "_").replace(" ", "_") for k in key)
        return self.root / self.protocol / f"{name}.json"

    def get(self, key: tuple[Any, ...], compute: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        path = self.path(*key)
        if path.exists():
            return read_json(path)
        value = compute()
        write_json(path, value)
        self.computed.append(path.stem)
        return read_json(path)  # the same types on every path (lists, not arrays)


def values_list(values: np.ndarray) -> list[float]:
    """Per-episode results as stored in a cell (paired statistics are computed from them later)."""
    return [round(float(v), 6) for v in values]


__all__ = ["CellStore", "values_list"]
