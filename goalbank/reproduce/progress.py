"""A long run's progress between its iterations, so a stop costs at most one iteration.

An MTL run is one cell of about an hour; a session that ends mid-run used to lose all of it.
After each iteration the run writes its policy's weights and its JSON-able state (one outcome
per iteration done) to `<cell>.progress.safetensors`, atomically and under the cell's claim,
and a later attempt at the same cell continues from there. The run is deterministic given the
weights and its state (rollout and pairing seeds come from the task seed and iteration), so a
resumed run gives the result an uninterrupted one would. The file is committed with the cells,
because the next session starts from a fresh clone, and removed once the cell is written.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from goalbank.errors import GoalbankError
from goalbank.fileio import atomic_write_bytes
from goalbank.protocol import PolicyAdapter


class ProgressMismatchError(GoalbankError):
    """A progress file whose weights do not fit this policy: resuming from it would be a different run."""

    def __init__(self, path: Path, why: str) -> None:
        super().__init__(f"{path} was saved by a different policy ({why})",
                         hint="delete that file to restart its run from the first iteration; nothing else is lost")
        self.path = path


def progress_path(cell: Path) -> Path:
    return cell.with_name(f"{cell.stem}.progress.safetensors")


def module_weights(adapter: PolicyAdapter) -> dict[str, Any]:
    """Every module's state under `<module index>.<name>`: the file's layout, for saving and checking."""
    return {f"{i}.{name}": t for i, m in enumerate(adapter.modules()) for name, t in m.state_dict().items()}


def save_progress(path: Path, adapter: PolicyAdapter, state: dict[str, Any]) -> None:
    """The weights of every module of `adapter` and `state` (JSON), in one file written atomically."""
    from safetensors.torch import save

    tensors = {k: t.detach().clone().contiguous() for k, t in module_weights(adapter).items()}
    atomic_write_bytes(path, save(tensors, metadata={"state": json.dumps(state, default=str)}))


def load_progress(path: Path, adapter: PolicyAdapter) -> dict[str, Any] | None:
    """Load the saved weights into `adapter` and return the saved state; None if there is none.
    Raises ProgressMismatchError, loading nothing, if the weights do not fit `adapter`."""
    if not path.exists():
        return None
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        state = json.loads(f.metadata()["state"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open has no iterator)
    wanted = {k: tuple(t.shape) for k, t in module_weights(adapter).items()}
    found = {k: tuple(t.shape) for k, t in tensors.items()}
    if found != wanted:  # checked before loading anything: torch would load the weights that fit
        odd = sorted(set(found) ^ set(wanted)) or sorted(k for k in found if found[k] != wanted[k])
        raise ProgressMismatchError(path, f"weights that differ from this policy's: {', '.join(odd[:3])}")
    for i, m in enumerate(adapter.modules()):
        prefix = f"{i}."
        m.load_state_dict({k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)})
    adapter.forget_fingerprint()
    return state


__all__ = ["ProgressMismatchError", "load_progress", "progress_path", "save_progress"]
