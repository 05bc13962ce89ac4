"""An episode's frames for a person to watch, as PNGs the page plays.

Records whose observations are RGB frames (Minecraft, LeRobot cameras) are shown as they are.
Others (BabyAI's symbolic 7x7 view) are replayed: the task's environment is reset with the
episode's seed and stepped with its recorded actions, and each step's whole scene is rendered.
The environment is deterministic given the seed, so the replay is the episode. Frames go to
`label-media/<id>/` in the run folder once, so a restarted server does not render them again.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from goalbank.protocol import Trajectory

#: an RGB frame a person can watch is at least this many pixels on a side; BabyAI's (7, 7, 3)
#: symbolic view has the same layout but is object/colour/state ids, not colours
MIN_SIDE = 32


def recorded_frames(traj: Trajectory) -> np.ndarray | None:
    """The episode's camera frames (T, H, W, 3) if its observations hold any."""
    return next((v for v in traj.obs.values() if v.ndim == 4 and v.shape[-1] == 3 and v.dtype == np.uint8
                 and min(v.shape[1:3]) >= MIN_SIDE), None)


def replay_episode[T](traj: Trajectory, spec: Any, adapter: Any, observe: Callable[[Any], T]) -> list[T]:
    """`observe(env)` after the reset and after every recorded action of the episode, replayed
    in the task's environment from its seed (deterministic given the seed: the episode itself)."""
    from goalbank.envs import env_factory

    split = traj.scenario if traj.scenario in ("train", *spec.eval) else "train"
    env = env_factory(spec, split, adapter)()
    try:
        env.reset(seed=traj.seed)
        seen = [observe(env)]
        for t in range(traj.length):
            env.step(adapter.env_action({k: v[t:t + 1] for k, v in traj.actions.items()}, 0))
            seen.append(observe(env))
        return seen
    finally:
        env.close()


def replayed_frames(traj: Trajectory, spec: Any, adapter: Any) -> list[np.ndarray]:
    from goalbank.runtime.video import frame_of

    return replay_episode(traj, spec, adapter, frame_of)


def write_frames(traj: Trajectory, folder: Path, spec: Any, adapter: Any) -> int:
    """Write the episode's frames as NNNN.png (once); returns how many there are."""
    from PIL import Image

    done = folder / "count"
    if done.exists():
        return int(done.read_text())
    frames = recorded_frames(traj)
    images = list(frames) if frames is not None else replayed_frames(traj, spec, adapter)
    folder.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(images):
        Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(folder / f"{i:04d}.png")
    done.write_text(str(len(images)))  # written last: a cut render is redone
    return len(images)
