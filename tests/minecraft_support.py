"""Test support for the Minecraft adapters: tiny real MineStudio models, and a FAKE engine.

`FakeMinecraftEngine` is a mock, named as such. It stands where we cannot reach here: the Java
Minecraft engine behind MineStudio's `HumanSurvival(...).make()` (downloaded from the hub, run
under Java and a virtual display). Everything above it is real: `MinecraftSim` (action
conversion, reset/no-op frames, frame resizing) and MineStudio's own callbacks (commands,
inventory, mobs, masks, rewards). The fake follows the interface MinecraftSim calls:
`seed`, `reset`, `step`, `execute_cmd`, `noop_action`, `action_space.no_op`, `close`.

Its world: the episode seed draws a per-step chance that an `attack` mines one block of
`TARGET`; frames encode the seed and step, so different episodes look different.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

TARGET = "obsidian"
TINY_GROOT = {
    "backbone": "test_vit",
    "hiddim": 64,
    "video_encoder_kwargs": {"num_spatial_layers": 1, "num_temporal_layers": 1, "num_heads": 8},
    "image_encoder_kwargs": {"num_layers": 1, "num_heads": 8},
    "decoder_kwargs": {"num_layers": 1, "num_heads": 8, "timesteps": 8, "mem_len": 8},
}
MINECLIP = {  # MineCLIP's size is fixed by its code; these are the official arguments
    "arch": "vit_base_p16_fz.v2.t2",
    "hidden_dim": 512,
    "image_feature_dim": 512,
    "mlp_adapter_spec": "v0-2.t0",
    "pool_type": "attn.d2.nh8.glusw",
    "resolution": [160, 256],
}
TINY_STEVE = {
    "mineclip_kwargs": MINECLIP,
    "prior_kwargs": {"input_dim": 512, "hidden_dim": 32, "latent_dim": 16},
    "policy_kwargs": {
        "recurrence_type": "transformer",
        "img_shape": [32, 32, 3],
        "hidsize": 64,
        "impala_width": 1,
        "impala_chans": [8, 16, 16],
        "attention_heads": 4,
        "timesteps": 8,
        "attention_memory_size": 16,
        "n_recurrence_layers": 1,
    },
}


class _NoOpSpace:
    def no_op(self) -> dict[str, Any]:
        return {"attack": np.array(0), "camera": np.array([0.0, 0.0]), "inventory": np.array(0)}


class FakeMinecraftEngine:
    """MOCK of the Java engine (see module docstring). Records every command and action."""

    instances: list[FakeMinecraftEngine] = []  # noqa: RUF012

    def __init__(self, resolution: tuple[int, int] = (640, 360), **spec_kwargs: Any) -> None:
        self.width, self.height = resolution
        self.spec_kwargs = spec_kwargs
        self.action_space = _NoOpSpace()
        self.world_seed = 0
        self.commands: list[str] = []
        self.actions: list[dict[str, Any]] = []
        self.resets = 0
        FakeMinecraftEngine.instances.append(self)

    def make(self) -> FakeMinecraftEngine:  # HumanSurvival(...).make()
        return self

    def seed(self, seed: int) -> None:
        self.world_seed = int(seed)

    def _obs(self) -> dict[str, Any]:
        pov = np.zeros((self.height, self.width, 3), dtype=np.uint8)
        pov[..., 0] = (self.world_seed * 37) % 256
        pov[..., 1] = (self.t * 11) % 256
        pov[: self.height // 2, :, 2] = 255 * (self.mined % 2)
        return {"pov": pov, "inventory": {k: dict(v) for k, v in self.inventory.items()}}

    def _info(self) -> dict[str, Any]:
        return {"mine_block": {TARGET: self.mined}, "pickup": {}, "kill_entity": {}}

    def reset(self) -> dict[str, Any]:
        self.resets += 1
        rng = np.random.default_rng(self.world_seed)
        self.p_mine = float(rng.uniform(0.0, 0.6))
        self.rng = np.random.default_rng(self.world_seed + 1)
        self.t, self.mined = 0, 0
        self.inventory = {i: {"type": "none", "quantity": 0} for i in range(36)}
        return self._obs()

    def step(self, action: dict[str, Any]) -> tuple[dict, float, bool, dict]:
        self.actions.append(dict(action))
        self.t += 1
        if int(np.asarray(action.get("attack", 0)).reshape(-1)[0]) == 1 and self.rng.random() < self.p_mine:
            self.mined += 1
        obs = self._obs()
        return obs, 0.0, False, {**self._info(), **obs}

    def noop_action(self) -> dict[str, Any]:
        return self.action_space.no_op()

    def execute_cmd(self, cmd: str) -> tuple[dict, float, bool, dict]:
        self.commands.append(cmd)
        m = re.match(r"/replaceitem entity @\w (\S+) minecraft:(\w+) (\d+)", cmd)
        if m:  # InitInventoryCallback checks that the slots it filled are not empty
            slot = len([v for v in self.inventory.values() if v["type"] != "none"])
            self.inventory[slot] = {"type": m.group(2), "quantity": int(m.group(3))}
        obs = self._obs()
        return obs, 0.0, False, {**self._info(), **obs}

    def close(self) -> None:
        pass


@contextlib.contextmanager
def fake_engine(monkeypatch: Any) -> Iterator[type[FakeMinecraftEngine]]:
    """Put the fake engine behind the real MinecraftSim, and tell both MineStudio's and
    goalbank's engine checks that it is installed."""
    from goalbank.adapters.minecraft import engine
    from minestudio.simulator import entry

    FakeMinecraftEngine.instances = []
    with monkeypatch.context() as m:  # undone when the block ends, not at test teardown
        m.setattr(entry, "HumanSurvival", FakeMinecraftEngine)
        m.setattr(entry, "check_engine", lambda *a, **k: None)
        m.setattr(engine, "simulator_problems", lambda: [])
        yield FakeMinecraftEngine


def tiny_groot(seed: int = 0) -> Any:
    from goalbank.adapters.groot.adapter import build_policy

    torch.manual_seed(seed)
    return build_policy(dict(TINY_GROOT))


def tiny_steve(seed: int = 0) -> Any:
    from minestudio.models.steve_one.body import SteveOnePolicy

    torch.manual_seed(seed)
    return SteveOnePolicy(**TINY_STEVE)


def write_video(path: Path, frames: int = 8, size: int = 32, seed: int = 0) -> Path:
    """A small lossless-enough mp4 (the real reference videos come from PGT's repository)."""
    import av

    rng = np.random.default_rng(seed)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("mpeg4", rate=20)
        stream.width = stream.height = size
        stream.pix_fmt = "yuv420p"
        for _ in range(frames):
            img = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def word_tokenizer(folder: Path) -> Path:
    """A real `transformers` tokenizer saved locally, standing in for CLIP's (a hub download):
    MineCLIP only needs its ids, `bos_token_id` and `eos_token_id`."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    words = [
        "<pad>",
        "<|startoftext|>",
        "<|endoftext|>",
        "<unk>",
        "mine",
        "obsidian",
        "chop",
        "a",
        "tree",
        "collect",
        "wood",
        "dirt",
    ]
    tok = Tokenizer(models.WordLevel({w: i for i, w in enumerate(words)}, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token="<|startoftext|>",
        eos_token="<|endoftext|>",
        pad_token="<pad>",
        unk_token="<unk>",
    )
    fast.save_pretrained(folder)
    return folder


class FakeEngineEnvFactory:
    """A picklable env factory for worker processes: each worker installs the FAKE engine in
    its own MineStudio module (monkeypatching does not cross process boundaries)."""

    def __init__(
        self, options: dict[str, Any], max_steps: int, obs_size: tuple[int, int], install: bool = True
    ) -> None:
        self.options, self.max_steps, self.obs_size = options, max_steps, obs_size
        self.install = install  # False in the test process itself (it uses `fake_engine`)

    def __call__(self) -> Any:
        from goalbank.adapters.minecraft import engine
        from goalbank.adapters.minecraft.env import MinecraftTaskEnv
        from minestudio.simulator import entry

        if self.install:
            entry.HumanSurvival = FakeMinecraftEngine
            entry.check_engine = lambda *a, **k: None
            engine.simulator_problems = lambda: []
        return MinecraftTaskEnv(self.options, self.max_steps, self.obs_size)
