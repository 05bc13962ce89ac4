"""The `groot` adapter: MineStudio's GrootPolicy, frozen, with its latent z as the goal.

How the goal reaches the network without re-implementing it: GrootPolicy.forward looks up
`condition_cache[input["ref_video_path"]]` and, if present, uses `posterior_dist["z"]` as the
extra token fused with the image tokens. We place our (differentiable) z there under a private
key for the duration of one call and remove it afterwards, so the policy's own fuser, decoder
and action head compute every log-prob.

Pitfalls handled (shared/notes/minestudio.md, verified against minestudio 1.1.6):
* `Decoder.first` is cached from the first call's (B, T); it is set for every call and
  restored after, so upstream inference in the same process is unaffected;
* `LatentSpace` samples in train mode: the policy is kept in eval mode and frozen;
* the backbone download in the constructor (see minecraft.policy.offline_backbone).

Speed hook: the backbone (+ 1x1 up-projection) over every frame does not depend on z, so
`goal_independent_features` runs it once; `log_probs` then feeds those features through the
same forward with the backbone stages swapped for identities for the duration of the call.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any, ClassVar

import torch
from einops import rearrange
from goalbank.adapters.minecraft.policy import (
    MINECRAFT_TUNING,
    MinePolicyAdapter,
    load_pretrained,
    offline_backbone,
)
from goalbank.adapters.minecraft.videos import resolve_video

from goalbank.errors import InvalidGoalError
from goalbank.protocol import TrajectoryBatch, reports_build_options

HUB_ID = "CraftJarvis/MineStudio_GROOT.18w_EMA"
HUB_HINT = (
    f"download the weights where the hub is reachable: `huggingface-cli download {HUB_ID} --local-dir "
    "~/models/groot` (config.json + model.safetensors), copy that folder here, and pass "
    "-O checkpoint=~/models/groot (or set GOALBANK_GROOT_CHECKPOINT)"
)


class _Features(torch.nn.Module):
    """Stands in for the backbone while cached features are fed (it must be an nn.Module:
    `backbone` is a registered child of the policy)."""

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        return [x]


def _identity(x: torch.Tensor) -> torch.Tensor:
    return x


class GrootAdapter(MinePolicyAdapter):
    name = "groot"
    tuning_defaults: ClassVar[dict[str, Any]] = dict(MINECRAFT_TUNING)

    def __init__(
        self,
        policy: Any,
        *,
        source: str,
        frame_size: int | None = None,
        chunk: int | None = None,
        videos: str | None = None,
        feature_dtype: str = "float32",
    ) -> None:
        if feature_dtype not in ("float32", "bfloat16", "float16"):
            raise InvalidGoalError(
                f"feature_dtype must be float32, bfloat16 or float16, not {feature_dtype!r}"
            )
        # the cache holds hiddim x 7 x 7 floats per frame (196 KiB in float32 for the released
        # GROOT): 16-bit storage halves it, at the price of log-probs that are no longer exact
        self.feature_dtype = getattr(torch, feature_dtype)
        self.policy = policy
        policy.eval()
        for p in policy.parameters():
            p.requires_grad_(False)
        self.source = source
        self.hiddim = int(policy.updim.out_channels)
        self.chunk = int(chunk or policy.timesteps)
        # the tutorial config's ViT-B/32-CLIP has a fixed 224x224 position embedding
        self._frame = int(frame_size or 224)
        self.videos = videos
        self._key = f"goalbank-goal-{id(self)}"
        _ = self.fingerprint  # hash the real weights now, never while stages are swapped

    @property
    def goal_shape(self) -> tuple[int, ...]:
        return (self.hiddim,)

    @property
    def frame_size(self) -> tuple[int, int]:
        return (self._frame, self._frame)

    def config(self) -> dict[str, Any]:
        # what determines behaviour: the architecture and the frame size (not where the weights
        # came from, so a local copy of a hub checkpoint has the same fingerprint)
        hp = dict(getattr(self.policy, "_hub_mixin_config", None) or {})
        return {"frame_size": self._frame, "policy": hp}

    # --- goals ----------------------------------------------------------------------------
    def initial_goal(self, prompt: dict[str, Any]) -> torch.Tensor:
        """z from the reference video, through GROOT's own video encoder (posterior mean)."""
        import contextlib as cl
        import io

        path = resolve_video(prompt, self.videos)
        with torch.no_grad(), cl.redirect_stdout(io.StringIO()):  # encode_video prints banners
            cond = self.policy.encode_video(str(path), resolution=self.frame_size)
        return cond["posterior_dist"]["z"].reshape(self.hiddim).float().clone()

    # --- the goal route -------------------------------------------------------------------
    @contextlib.contextmanager
    def _goal_installed(self, goal: torch.Tensor, b: int, t: int) -> Iterator[None]:
        self.check_goal(goal)
        z = goal.to(self.placement.device, torch.float32).view(1, 1, -1).expand(b * t, 1, self.hiddim)
        decoder = self.policy.decoder
        had_first, old_first = hasattr(decoder, "first"), getattr(decoder, "first", None)
        decoder.first = torch.zeros((b, t), dtype=torch.bool, device=self.placement.device)
        # prior_dist is only echoed back by forward, but it must be present
        self.policy.condition_cache[self._key] = {"posterior_dist": {"z": z}, "prior_dist": {}}
        try:
            yield
        finally:
            del self.policy.condition_cache[self._key]
            if had_first:
                decoder.first = old_first
            else:
                del decoder.first

    @contextlib.contextmanager
    def _features_fed(self) -> Iterator[None]:
        policy = self.policy
        saved = policy.transforms, policy.backbone, policy.updim
        # `transforms` is a plain attribute (a torchvision Compose), the other two are child modules
        policy.transforms, policy.backbone, policy.updim = _identity, _Features(), torch.nn.Identity()
        try:
            yield
        finally:
            policy.transforms, policy.backbone, policy.updim = saved

    def _forward(
        self, images: torch.Tensor, goal: torch.Tensor, state: Any, features: torch.Tensor | None
    ) -> tuple[dict[str, torch.Tensor], Any]:
        b, t = images.shape[:2]
        with self._goal_installed(goal, b, t):
            if features is None:
                inp = {"image": images.float(), "ref_video_path": self._key}
                latents, state = self.policy(inp, state)
            else:
                with self._features_fed():
                    inp = {
                        "image": rearrange(features.float(), "b t c h w -> b t h w c"),
                        "ref_video_path": self._key,
                    }
                    latents, state = self.policy(inp, state)
        return latents["pi_logits"], state

    def _policy_state(self, batch_size: int) -> list[torch.Tensor]:
        return self.policy.initial_state(batch_size)

    @torch.no_grad()
    def goal_independent_features(self, batch: TrajectoryBatch) -> torch.Tensor:
        """Backbone + up-projection over every frame, (N, T, hiddim, h, w), computed once."""
        p = self.policy
        out = []
        for s in range(0, batch.horizon, self.chunk):
            images = self.placement.inputs(batch.obs["image"][:, s : s + self.chunk])
            b, t = images.shape[:2]
            x = p.transforms(rearrange(images.float(), "b t h w c -> (b t) c h w"))
            with self.placement.autocast():
                x = p.updim(p.backbone(x)[-1])
            out.append(rearrange(x, "(b t) c h w -> b t c h w", b=b, t=t).to(self.feature_dtype))
        return torch.cat(out, dim=1)


def build_policy(config: dict[str, Any]) -> Any:
    """A GrootPolicy from constructor kwargs (random weights; the backbone is not downloaded)."""
    from minestudio.models.groot_one.body import GrootPolicy

    with offline_backbone():
        return GrootPolicy(**config)


@reports_build_options
def load_adapter(
    spec: Any = None,
    checkpoint: str | None = None,
    frame_size: int | None = None,
    chunk: int | None = None,
    videos: str | None = None,
    feature_dtype: str = "float32",
) -> GrootAdapter:
    """Weights from `checkpoint` (a local folder or a hub id; default $GOALBANK_GROOT_CHECKPOINT,
    else MineStudio's released GROOT on the hub)."""
    from minestudio.models.groot_one.body import GrootPolicy

    checkpoint = checkpoint or os.environ.get("GOALBANK_GROOT_CHECKPOINT") or HUB_ID
    with offline_backbone():
        policy = load_pretrained(GrootPolicy, checkpoint, hub_hint=HUB_HINT)
    return GrootAdapter(
        policy,
        source=checkpoint,
        frame_size=frame_size,
        chunk=chunk,
        videos=videos,
        feature_dtype=feature_dtype,
    )
