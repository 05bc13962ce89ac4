"""What GROOT and STEVE-1 share behind the goalbank protocol: MineStudio's agent action format,
sampling from its action heads, chunked log-probs with the recurrent state carried across
chunks, and loading weights from a local folder or a hub id with errors that say what to do.

Actions are MineStudio's agent format: `buttons` (8641 joint button combinations) and `camera`
(121 = 11x11 bins), each stored as int64 of shape (T, 1). The no-op is buttons 0, camera 60.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalbank.errors import CorruptFileError, InvalidGoalError, NotFoundError
from goalbank.placement import Placement
from goalbank.protocol import ActOutput, Arrays, PolicyAdapter, TrajectoryBatch, sample_categorical

ACTION_KEYS = ("buttons", "camera")

# the paper's Minecraft recipe (Table hp_minecraft), for GROOT and STEVE-1 alike: Adam lr 1e-2
# full-batch, beta 0.6, 180 positive and 180 negative samples, 1,000 evaluation episodes; goals
# kept by held-out pair loss as in the official code, and iterations gated on validation seeds
MINECRAFT_TUNING: dict[str, Any] = {
    "lr": 1e-2,
    "beta": 0.6,
    "rollouts": 400,
    "pairs": 180,
    "pair_mode": "top_bottom",
    "checkpoint_select": "heldout_loss",
    "eval_episodes": 1000,
    "val_episodes": 100,
    "preflight_episodes": 100,
    "envs": 8,
    "logp_batch": 16,
    # 400 rollouts x 200 frames are ~12 GB of frames: read them from the records 16 at a time
    "stream_logps": True,
}

Logits = dict[str, torch.Tensor]


def renormalise(logits: Logits) -> Logits:
    """log-softmax per action key. GROOT's heads already return log-probs (a no-op then);
    STEVE-1's classifier-free guidance combines them as (1+s)*cond - s*uncond, which is not
    normalised, so log-probs must be taken after this (sampling does the same)."""
    return {k: torch.log_softmax(v.float(), dim=-1) for k, v in logits.items()}


@contextlib.contextmanager
def offline_backbone() -> Iterator[None]:
    """GROOT's constructor calls `timm.create_model(backbone, pretrained=True)`, a hub download,
    even when loading a checkpoint that already holds the backbone weights. Scoped to
    construction only, this forces `pretrained=False`: the one network boundary of GROOT."""
    from unittest import mock

    from minestudio.models.groot_one import body

    real = body.timm.create_model

    def create_model(name: str, pretrained: bool = False, **kwargs: Any) -> Any:
        return real(name, pretrained=False, **kwargs)

    with mock.patch.object(body.timm, "create_model", create_model):
        yield


def load_pretrained(cls: Any, checkpoint: str, *, hub_hint: str) -> Any:
    """`cls.from_pretrained(checkpoint)` for a local folder (config.json + model.safetensors, as
    `save_pretrained` writes) or a hub id, with a clear error when neither can be had."""
    path = Path(checkpoint).expanduser()
    looks_local = path.exists() or checkpoint.startswith((".", "/", "~")) or checkpoint.count("/") != 1
    if looks_local:
        if not path.is_dir():
            raise NotFoundError(f"checkpoint folder {path} does not exist", hint=hub_hint)
        missing = [f for f in ("config.json",) if not (path / f).is_file()]
        weights = [f for f in ("model.safetensors", "pytorch_model.bin") if (path / f).is_file()]
        if missing or not weights:
            raise NotFoundError(
                f"checkpoint folder {path} lacks {', '.join(missing + ([] if weights else ['model.safetensors']))}",
                hint=hub_hint,
            )
    try:
        return cls.from_pretrained(str(path) if looks_local else checkpoint)
    except (OSError, ValueError, RuntimeError) as e:
        if looks_local:
            raise CorruptFileError(f"cannot load checkpoint {path}: {e}", hint=hub_hint) from e
        raise NotFoundError(
            f"cannot fetch {checkpoint!r} from the Hugging Face hub ({type(e).__name__})", hint=hub_hint
        ) from e


class MinePolicyAdapter(PolicyAdapter):
    """Base for MineStudio policies; subclasses provide the goal route (`_forward`)."""

    policy: Any
    chunk: int

    # --- subclasses ------------------------------------------------------------------------
    def _forward(
        self, images: torch.Tensor, goal: torch.Tensor, state: Any, features: torch.Tensor | None
    ) -> tuple[Logits, Any]:
        """(B, t, H, W, 3) frames (or cached features), goal -> raw pi_logits (B, t, 1, n), state."""
        raise NotImplementedError

    def _policy_state(self, batch_size: int) -> list[torch.Tensor]:
        raise NotImplementedError

    @property
    def frame_size(self) -> tuple[int, int]:
        raise NotImplementedError

    # --- protocol --------------------------------------------------------------------------
    def move_modules(self, placement: Placement) -> None:
        """MineStudio's networks are written for float32 weights: move them to the device and
        run them under autocast in the compute dtype (how MineStudio trains in bf16)."""
        self.policy.to(device=placement.device)

    def modules(self) -> Iterable[torch.nn.Module]:
        return [self.policy]

    def env_options(self) -> dict[str, Any]:
        return {"obs_size": list(self.frame_size)}

    def preprocess(self, obs: Any) -> dict[str, np.ndarray]:
        image = np.asarray(obs["image"] if isinstance(obs, dict) else obs)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
            raise InvalidGoalError(
                f"expected an HxWx3 uint8 frame, got {image.dtype} {image.shape}",
                hint="run the policy on MinecraftSim observations (obs['image'])",
            )
        if tuple(image.shape[:2]) != tuple(self.frame_size):
            raise InvalidGoalError(
                f"frame is {image.shape[1]}x{image.shape[0]}, the policy takes {self.frame_size}",
                hint="build MinecraftSim with obs_size from the adapter's env_options()",
            )
        return {"image": image}

    def placed_state(self, batch_size: int) -> list[torch.Tensor]:
        """The policy's fresh recurrent state on its device (float32: autocast runs the rest)."""
        return [s.to(self.placement.device) for s in self._policy_state(batch_size)]

    def initial_state(self, batch_size: int) -> list[torch.Tensor]:
        return self.placed_state(batch_size)

    def reset_state(self, state: Any, index: int) -> Any:
        fresh = self.placed_state(1)
        out = [s.clone() for s in state]
        for s, f in zip(out, fresh, strict=True):
            s[index] = f[0]
        return out

    @torch.no_grad()
    def act(
        self, obs: Arrays, state: Any, goal: torch.Tensor, generators: Sequence[torch.Generator] | None
    ) -> ActOutput:
        images = self.placement.inputs(obs["image"]).unsqueeze(1)  # (B, 1, H, W, 3) uint8 on the device
        with self.placement.autocast():
            logits, state = self._forward(images, goal, state, None)
        logits = renormalise(logits)
        actions = {}
        for key in ACTION_KEYS:
            flat = logits[key][:, 0, 0]  # (B, n)
            actions[key] = sample_categorical(flat, generators).cpu().numpy().astype(np.int64)[:, None]
        return ActOutput(actions=actions, state=state)

    def env_action(self, actions: Arrays, index: int) -> Any:
        return {k: np.asarray(actions[k][index]).reshape(1).astype(np.int64) for k in ACTION_KEYS}

    def log_probs(
        self, batch: TrajectoryBatch, goal: torch.Tensor, features: Any | None = None
    ) -> torch.Tensor:
        """Log-probs (N, T) evaluated `self.chunk` steps at a time, the recurrent state carried
        from chunk to chunk (the decoder's memory is finite, so one forward over a long
        trajectory is not what the policy computes when it acts)."""
        state: Any = self.placed_state(batch.size)
        out = []
        for s in range(0, batch.horizon, self.chunk):
            sl = slice(s, min(s + self.chunk, batch.horizon))
            feats = None if features is None else features[:, sl]
            images = self.placement.inputs(batch.obs["image"][:, sl])
            with self.placement.autocast():
                logits, state = self._forward(images, goal, state, feats)
            actions = {k: batch.actions[k][:, sl].to(images.device).long().reshape(batch.size, -1, 1) for k in ACTION_KEYS}
            out.append(self.policy.pi_head.logprob(actions, renormalise(logits)).float())
        return torch.cat(out, dim=1)

    def check_goal(self, goal: torch.Tensor) -> None:
        if tuple(goal.shape) != tuple(self.goal_shape):
            raise InvalidGoalError(
                f"goal has shape {tuple(goal.shape)}, {self.name} takes {self.goal_shape}",
                hint="use a goal tuned for this policy (goalbank show TASK)",
            )
