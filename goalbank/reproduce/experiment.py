"""What an experiment is: a run over cells, a markdown section, an optional figure."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.runs import Runner


@dataclass(frozen=True)
class Experiment:
    name: str  # what `--only` takes
    title: str
    claim: str  # the paper's claim it tests
    run: Callable[[Runner, CellStore], dict[str, Any]]  # every number, JSON-able, with "verdicts"
    render: Callable[[dict[str, Any]], list[str]]  # the report's markdown lines
    plot: Callable[[dict[str, Any], Path], Path | None] | None = None


__all__ = ["Experiment"]
