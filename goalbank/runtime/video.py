"""Saving a few episodes as animated GIFs for a person to watch (`goalbank run --video DIR`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from goalbank.errors import GoalbankError
from goalbank.pools import SerialEnvPool
from goalbank.protocol import StepResult


def frame_of(env: Any) -> np.ndarray:
    """The whole scene as an RGB image (minigrid's `get_frame`, else gymnasium's `render`)."""
    base = getattr(env, "unwrapped", env)
    if hasattr(base, "get_frame"):
        return np.asarray(base.get_frame(highlight=True, tile_size=24))
    render = getattr(env, "render", None)
    image = render() if callable(render) else None
    if image is None:
        raise GoalbankError(f"{type(base).__name__} renders no frames, so --video cannot record it",
                            hint="drop --video, or give the environment a get_frame() or an rgb_array render()")
    return np.asarray(image)


class RecordingPool(SerialEnvPool):
    """A serial pool that keeps every frame of every episode, by seed."""

    def __init__(self, make_env: Any, num_envs: int) -> None:
        super().__init__(make_env, num_envs)
        self.seed_of: list[int | None] = [None] * num_envs
        self.frames: dict[int, list[np.ndarray]] = {}

    def reset(self, slot: int, seed: int) -> Any:
        obs = super().reset(slot, seed)
        self.seed_of[slot] = seed
        self.frames[seed] = [frame_of(self.envs[slot])]
        return obs

    def step(self, actions: Any) -> StepResult:
        res = super().step(actions)
        for slot, action in enumerate(actions):
            seed = self.seed_of[slot]
            if action is not None and seed is not None:
                self.frames[seed].append(frame_of(self.envs[slot]))
        return res

    def save(self, folder: Path, name: str, fps: int = 6) -> list[Path]:
        from PIL import Image

        folder.mkdir(parents=True, exist_ok=True)
        paths = []
        for seed, frames in self.frames.items():
            path = folder / f"{name}-seed{seed}.gif"
            images = [Image.fromarray(f.astype(np.uint8)) for f in frames]
            images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
            paths.append(path)
        return paths
