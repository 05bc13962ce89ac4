"""An OpenVLA-shaped policy: Hugging Face causal LM + image patch projector + action tokenizer.

The language model is any `AutoModelForCausalLM` (OpenVLA's is Llama-2); the adapter only uses
the interface OpenVLA's own forward uses: `get_input_embeddings()` and a forward over
`inputs_embeds`. Image patch embeddings go right after BOS, as in OpenVLA's multimodal forward.
The projector stands in for Prismatic's fused DINOv2+SigLIP backbone and MLP projector.
"""

from __future__ import annotations

import numpy as np
import torch
from goalbank.adapters.openvla.configuration_openvla import OpenVLAStyleConfig
from torch import nn


class PatchProjector(nn.Module):
    """Images (B, 3, H, W) in [0, 1] -> patch embeddings (B, P, D)."""

    def __init__(self, cfg: OpenVLAStyleConfig, hidden: int) -> None:
        super().__init__()
        self.cfg = cfg
        n_in = 3 * cfg.patch_size**2 * len(cfg.image_keys)
        self.mlp = nn.Sequential(nn.Linear(n_in, hidden), nn.GELU(), nn.Linear(hidden, hidden))

    def forward(self, images: list[torch.Tensor]) -> torch.Tensor:
        s, p = self.cfg.image_size, self.cfg.patch_size
        views = []
        for img in images:  # cameras are stacked channel-wise per patch (Prismatic fuses backbones)
            x = nn.functional.interpolate(img.float(), size=(s, s), mode="bilinear", align_corners=False)
            x = (x - 0.5) / 0.5
            x = x.unfold(2, p, p).unfold(3, p, p)  # (B, 3, s/p, s/p, p, p)
            views.append(x.permute(0, 2, 3, 1, 4, 5).reshape(x.shape[0], -1, 3 * p * p))
        x = torch.cat(views, dim=-1)  # resampled in float32, projected in the weights' dtype
        return self.mlp(x.to(next(self.mlp.parameters()).dtype))


class ActionTokenizer:
    """OpenVLA's convention: 256 uniform bins on [-1, 1]; bin i is vocab id vocab_size - i."""

    def __init__(self, vocab_size: int, n_bins: int = 256) -> None:
        self.vocab_size = vocab_size
        self.n_bins = n_bins
        self.bins = np.linspace(-1.0, 1.0, n_bins)
        self.centers = (self.bins[:-1] + self.bins[1:]) / 2.0

    @property
    def first_id(self) -> int:
        return self.vocab_size - self.n_bins

    def encode(self, actions: np.ndarray) -> np.ndarray:
        """Normalised actions in [-1, 1] -> token ids (the last n_bins ids of the vocabulary)."""
        return self.vocab_size - np.digitize(np.clip(actions, -1.0, 1.0), self.bins)

    def decode(self, token_ids: np.ndarray) -> np.ndarray:
        """Token ids -> bin centres in [-1, 1]; ids outside the action range clip, as OpenVLA's do."""
        idx = np.clip(self.vocab_size - np.asarray(token_ids) - 1, 0, self.centers.shape[0] - 1)
        return self.centers[idx]


class OpenVLAStyle(nn.Module):
    """The frozen policy: projector + language model, both plain modules."""

    def __init__(self, cfg: OpenVLAStyleConfig, language_model: nn.Module) -> None:
        super().__init__()
        self.cfg = cfg
        self.language_model = language_model
        self.projector = PatchProjector(cfg, language_model.get_input_embeddings().embedding_dim)

    def get_input_embeddings(self) -> nn.Module:
        return self.language_model.get_input_embeddings()

    def logits(self, inputs_embeds: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
        out = self.language_model(inputs_embeds=inputs_embeds, attention_mask=attention_mask, use_cache=False)
        return out.logits
