"""Run folders: where a tuning run keeps its rollouts and per-iteration results, and resumes.

Run folders are not bank data. They live under a runs root of their own: `--runs-root`, else
`$GOALBANK_RUNS`, else the bank's default (for a local bank, `BANK/runs`, as in 0.1). A run's
folder is named by its inputs, so re-running the same command finds it and resumes: finished
episodes are not collected again, and finished iterations are read back, not redone.

    RUNS/<task>/<digest>-seed<k>/
        config.json                  the inputs (tuning config, task spec, adapter identity)
        iter-<i>/rollouts/           the iteration's episodes (goalbank.records)
        iter-<i>/pairs.json          the preference pairs
        iter-<i>/goal.safetensors    the goal after the iteration
        iter-<i>/result.json         written last: the iteration is finished
        report.json                  the whole run's report
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file
from safetensors.torch import save as save_tensors

from goalbank.fileio import atomic_write_bytes, read_json, stable_digest, write_json


def runs_root(bank: Any, explicit: str | os.PathLike[str] | None = None) -> Path:
    """Where run folders go: explicit > $GOALBANK_RUNS > the bank's default runs root."""
    if explicit is not None:
        return Path(explicit)
    env = os.environ.get("GOALBANK_RUNS")
    if env:
        return Path(env)
    return Path(bank.default_runs_root())


class IterationFolder:
    """One iteration's files; `result.json` is written last and marks it finished."""

    def __init__(self, path: Path) -> None:
        self.path = path

    @property
    def rollouts_dir(self) -> Path:
        return self.path / "rollouts"

    def result(self) -> dict[str, Any] | None:
        """The finished iteration's result, or None if it has not finished."""
        done = self.path / "result.json"
        return read_json(done) if done.exists() else None

    def goal(self) -> torch.Tensor:
        return load_file(str(self.path / "goal.safetensors"))["goal"]

    def write(self, name: str, obj: Any) -> None:
        write_json(self.path / name, obj)

    def read(self, name: str) -> Any | None:
        p = self.path / name
        return read_json(p) if p.exists() else None

    def finish(self, result: dict[str, Any], goal: torch.Tensor) -> None:
        """Goal first, then the result: a kill between the two leaves the iteration unfinished."""
        atomic_write_bytes(self.path / "goal.safetensors", save_tensors({"goal": goal.detach().cpu().contiguous()}))
        write_json(self.path / "result.json", result)


class RunFolder:
    """A tuning run's folder, named by the run's inputs."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)

    @classmethod
    def for_inputs(cls, root: Path, task: str, inputs: dict[str, Any], seed: int, kind: str = "") -> RunFolder:
        """The folder for these inputs under `root` (the same inputs give the same folder)."""
        prefix = f"{kind}-" if kind else ""
        return cls(root / task / f"{prefix}{stable_digest(inputs)}-seed{seed}")

    def iteration(self, i: int) -> IterationFolder:
        return IterationFolder(self.path / f"iter-{i}")

    def write(self, name: str, obj: Any) -> None:
        write_json(self.path / name, obj)

    def read(self, name: str) -> Any | None:
        p = self.path / name
        return read_json(p) if p.exists() else None

    def has(self, name: str) -> bool:
        """Whether an earlier run of these inputs already wrote `name` (without reading it)."""
        return (self.path / name).exists()

    def write_tensor(self, name: str, tensor: torch.Tensor) -> None:
        atomic_write_bytes(self.path / f"{name}.safetensors", save_tensors({name: tensor.detach().cpu().contiguous()}))

    def read_tensor(self, name: str) -> torch.Tensor:
        return load_file(str(self.path / f"{name}.safetensors"))[name]

    def __str__(self) -> str:
        return str(self.path)


__all__ = ["IterationFolder", "RunFolder", "runs_root"]
