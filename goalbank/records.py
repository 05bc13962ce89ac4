"""Trajectory records on disk: lossless, documented, resumable, never pickled.

A rollout set is a directory::

    manifest.json                 {"format": "goalbank.rollouts/1", task, split, adapter,
                                   policy_fingerprint, goal_ref, goal_sha256, ...}
    goal.safetensors              the goal the episodes were collected with
    episodes/<seed>.safetensors   one episode: obs.<key> (T, ...), actions.<key> (T, ...),
                                  rewards (T,), with the episode's fields (id, seed, scenario,
                                  success, return, length, goal_ref, info) as JSON metadata

Every file is written to a temporary name and renamed into place, so an interrupted
collection leaves only whole episodes, and resuming skips exactly those.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.numpy import load as np_load
from safetensors.numpy import save as np_save

from goalbank.errors import CorruptFileError, GoalbankError
from goalbank.fileio import atomic_write_bytes
from goalbank.protocol import Trajectory

FORMAT = "goalbank.rollouts/1"


def goal_sha256(goal: Any) -> str:
    import torch

    t = goal.detach().to("cpu").contiguous()
    return hashlib.sha256(
        str((t.dtype, tuple(t.shape))).encode() + t.reshape(-1).view(torch.uint8).numpy().tobytes()
    ).hexdigest()


def episode_to_bytes(traj: Trajectory) -> bytes:
    tensors: dict[str, np.ndarray] = {f"obs.{k}": np.ascontiguousarray(v) for k, v in traj.obs.items()}
    tensors.update({f"actions.{k}": np.ascontiguousarray(v) for k, v in traj.actions.items()})
    tensors["rewards"] = np.ascontiguousarray(traj.rewards, dtype=np.float32)
    meta = {
        "id": traj.id,
        "seed": traj.seed,
        "scenario": traj.scenario,
        "success": bool(traj.success),
        "return": traj.ret,
        "length": traj.length,
        "goal_ref": traj.goal_ref,
        "info": traj.info,
    }
    return np_save(
        tensors, metadata={"format": FORMAT, "episode": json.dumps(meta, sort_keys=True, default=str)}
    )


def episode_from_bytes(data: bytes, where: str) -> Trajectory:
    try:
        header = json.loads(data[8 : 8 + int.from_bytes(data[:8], "little")])
        if header["__metadata__"]["format"] != FORMAT:
            raise ValueError(f"format {header['__metadata__']['format']!r}")
        meta = json.loads(header["__metadata__"]["episode"])
        tensors = np_load(data)
    except Exception as e:  # safetensors raises its own error types
        raise CorruptFileError(
            f"{where}: unreadable episode record ({e})",
            hint="delete the damaged episode file; resuming the collection re-runs it",
        ) from e
    obs = {k[4:]: v for k, v in tensors.items() if k.startswith("obs.")}
    actions = {k[8:]: v for k, v in tensors.items() if k.startswith("actions.")}
    return Trajectory(
        id=meta["id"],
        obs=obs,
        actions=actions,
        rewards=tensors["rewards"],
        success=meta["success"],
        seed=int(meta["seed"]),
        scenario=meta["scenario"],
        goal_ref=meta["goal_ref"],
        info=meta.get("info", {}),
    )


class RolloutSet:
    """A directory of recorded episodes collected with one goal on one policy."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    @property
    def id(self) -> str:
        return self.root.name

    def manifest(self) -> dict[str, Any]:
        try:
            return json.loads((self.root / "manifest.json").read_text())
        except FileNotFoundError:
            raise GoalbankError(f"{self.root} is not a rollout set (no manifest.json)") from None
        except ValueError as e:
            raise CorruptFileError(f"{self.root / 'manifest.json'}: not valid JSON ({e})") from e

    def open(self, manifest: dict[str, Any], goal: Any) -> None:
        """Create the set, or check that an existing one was collected with the same goal and
        policy (so resuming never mixes episodes of two goals)."""
        from safetensors.torch import save as st_save

        manifest = {"format": FORMAT, **manifest, "goal_sha256": goal_sha256(goal)}
        if (self.root / "manifest.json").exists():
            old = self.manifest()
            keys = (
                "task",
                "split",
                "adapter",
                "policy_fingerprint",
                "goal_sha256",
                "max_steps",
                "sample_salt",
            )
            diff = [k for k in keys if old.get(k) != manifest.get(k)]
            if diff:
                raise GoalbankError(
                    f"{self.root} holds rollouts with a different {', '.join(diff)}; refusing to mix them",
                    hint="use a new run directory, or delete this one to start over",
                )
            return
        (self.root / "episodes").mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.root / "goal.safetensors", st_save({"goal": goal.detach().cpu().contiguous()}))
        atomic_write_bytes(self.root / "manifest.json", json.dumps(manifest, indent=1, sort_keys=True).encode())

    def done_seeds(self) -> set[int]:
        d = self.root / "episodes"
        if not d.exists():
            return set()
        return {int(p.stem) for p in d.glob("*.safetensors") if p.stem.lstrip("-").isdigit()}

    def write(self, traj: Trajectory) -> None:
        atomic_write_bytes(self.root / "episodes" / f"{traj.seed}.safetensors", episode_to_bytes(traj))

    def load(self, seeds: list[int] | None = None) -> list[Trajectory]:
        seeds = sorted(self.done_seeds()) if seeds is None else seeds
        out = []
        for s in seeds:
            p = self.root / "episodes" / f"{s}.safetensors"
            out.append(episode_from_bytes(p.read_bytes(), str(p)))
        return out
