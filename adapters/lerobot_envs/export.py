"""Export a goalbank rollout set as a LeRobotDataset v3, so the ecosystem's tools can open it.

Frames carry what the episodes recorded (observations in model-input form, the env action, and
the adapter's other action keys under `goalbank.<key>`), plus `next.reward`, `next.success`
and `next.done`, the columns `lerobot-eval` records. What a LeRobotDataset has no column for
(the goal reference and version, the seed, success and return per episode) goes in a side
index, `goalbank_index.json`, next to the dataset's `meta/` folder.

The dataset is written into a hidden staging folder and renamed into place only once
`finalize()` and the index are done: a failed export leaves nothing half-written.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from goalbank.errors import ConflictError, GoalbankError
from goalbank.protocol import Trajectory
from goalbank.records import RolloutSet

INDEX_NAME = "goalbank_index.json"
INDEX_FORMAT = "goalbank.lerobot_export/1"
_VERSION = re.compile(r":v(\d+)$")


def goal_version(goal_ref: str) -> int | None:
    """`task:v3` -> 3; a prompt goal (not yet in the bank) has no version."""
    m = _VERSION.search(goal_ref or "")
    return int(m.group(1)) if m else None


def _is_image(a: np.ndarray) -> bool:
    return a.dtype == np.uint8 and a.ndim == 4 and a.shape[1] in (1, 3)  # (T, C, H, W)


def _features(traj: Trajectory, use_videos: bool) -> dict[str, dict[str, Any]]:
    feats: dict[str, dict[str, Any]] = {}
    for k, a in traj.obs.items():
        if _is_image(a):
            _, c, h, w = a.shape
            feats[k] = {
                "dtype": "video" if use_videos else "image",
                "shape": (h, w, c),
                "names": ["height", "width", "channel"],
            }
        else:
            feats[k] = {"dtype": "float32", "shape": tuple(a.shape[1:]) or (1,), "names": None}
    for k, a in traj.actions.items():
        name = "action" if k == "action" else f"goalbank.{k}"
        dtype = "bool" if a.dtype == np.bool_ else "int64" if a.dtype.kind in "iu" else "float32"
        feats[name] = {"dtype": dtype, "shape": tuple(a.shape[1:]) or (1,), "names": None}
    if "action" not in feats:
        raise GoalbankError("the episodes record no 'action' key", hint="export rollouts of a LeRobot env")
    for k, dtype in (("next.reward", "float32"), ("next.success", "bool"), ("next.done", "bool")):
        feats[k] = {"dtype": dtype, "shape": (1,), "names": None}
    return feats


def _frame(traj: Trajectory, t: int, feats: dict[str, dict[str, Any]], task: str) -> dict[str, Any]:
    frame: dict[str, Any] = {}
    for k, a in traj.obs.items():
        v = a[t]
        frame[k] = np.ascontiguousarray(v.transpose(1, 2, 0)) if _is_image(a) else v.astype(np.float32)
    for k, a in traj.actions.items():
        name = "action" if k == "action" else f"goalbank.{k}"
        frame[name] = np.asarray(a[t]).astype(np.dtype(feats[name]["dtype"])).reshape(feats[name]["shape"])
    for k in list(frame):
        frame[k] = frame[k].reshape(feats[k]["shape"])
    last = t == traj.length - 1
    frame["next.reward"] = np.array([traj.rewards[t]], dtype=np.float32)
    frame["next.success"] = np.array([bool(traj.success and last)])
    frame["next.done"] = np.array([last])
    frame["task"] = task
    return frame


def export_lerobot_dataset(
    rollouts: RolloutSet | str | os.PathLike[str],
    root: str | os.PathLike[str],
    *,
    repo_id: str = "goalbank/rollouts",
    fps: int = 10,
    task: str | None = None,
    use_videos: bool = False,
    robot_type: str | None = None,
) -> Path:
    """Write `rollouts` as a LeRobotDataset at `root` (which must not exist); returns `root`.

    `task` is the per-frame task string (default: the rollout set's task name). Videos need an
    AV1 encoder; images (the default) need none.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rs = rollouts if isinstance(rollouts, RolloutSet) else RolloutSet(rollouts)
    manifest = rs.manifest()
    trajs = rs.load()
    if not trajs:
        raise GoalbankError(f"{rs.root} holds no episodes", hint="collect rollouts first")
    root = Path(root)
    if root.exists():
        raise ConflictError(
            f"{root} already exists", hint="export to a new folder (LeRobotDataset.create needs one)"
        )
    task_text = task or str(manifest.get("task", "goalbank rollouts"))
    feats = _features(trajs[0], use_videos)
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = root.parent / f".{root.name}.partial-{os.getpid()}"
    for traj in trajs[1:]:  # check everything before writing anything
        if set(_features(traj, use_videos)) != set(feats):
            raise GoalbankError(
                f"episode {traj.id} records different keys from {trajs[0].id}",
                hint="export rollout sets collected by one adapter on one env",
            )
    shutil.rmtree(staging, ignore_errors=True)
    ds = None
    try:
        ds = LeRobotDataset.create(
            repo_id=repo_id,
            fps=fps,
            features=feats,
            root=staging,
            robot_type=robot_type,
            use_videos=use_videos,
        )
        episodes = []
        for i, traj in enumerate(trajs):
            for t in range(traj.length):
                ds.add_frame(_frame(traj, t, feats, task_text))
            ds.save_episode()
            episodes.append(
                {
                    "episode_index": i,
                    "trajectory_id": traj.id,
                    "seed": traj.seed,
                    "scenario": traj.scenario,
                    "goal_ref": traj.goal_ref,
                    "goal_version": goal_version(traj.goal_ref),
                    "success": bool(traj.success),
                    "return": traj.ret,
                    "length": traj.length,
                }
            )
        ds.finalize()
        index = {
            "format": INDEX_FORMAT,
            "repo_id": repo_id,
            "rollout_set": rs.id,
            "source": str(rs.root),
            **{
                k: manifest.get(k)
                for k in ("task", "split", "adapter", "policy_fingerprint", "goal_sha256", "goal_ref")
            },
            "episodes": episodes,
        }
        (staging / INDEX_NAME).write_text(json.dumps(index, indent=1, sort_keys=True))
        os.replace(staging, root)
    except BaseException:
        if ds is not None:  # close its writers first, or they write into the folder after removal
            with contextlib.suppress(Exception):
                ds.finalize()
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return root


def read_index(root: str | os.PathLike[str]) -> dict[str, Any]:
    """The side index of an exported dataset: episode_index -> goal ref/version, seed, success."""
    p = Path(root) / INDEX_NAME
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise GoalbankError(f"{root} has no {INDEX_NAME}", hint="was it exported by goalbank?") from None
