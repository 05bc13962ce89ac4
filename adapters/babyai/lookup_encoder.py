"""The first conv as table lookups, for rollouts.

A BabyAI cell is an (object, colour, state) triple, 198 kinds in all, and `conv1` sees each cell
through three embeddings, so its output at a cell is the bias plus, for each of the 9 offsets
of its 3x3 window, a vector that depends only on that offset and the neighbour's kind. The
tables of those vectors are built once per rollout session from the current weights, and
`conv1` becomes one `embedding_bag` sum over 9 rows instead of a convolution over 48 channels,
equal to the conv up to float rounding (a test checks 1e-5). Tuning still runs the conv (it needs gradients
only for the goal, but must match the policy's definition exactly).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

N_OBJECTS, N_COLORS, N_STATES = 11, 6, 3
KINDS = N_OBJECTS * N_COLORS * N_STATES
EMPTY = KINDS  # the row for a position outside the grid (the conv's zero padding)


def window_positions(size: int = 7) -> torch.Tensor:
    """(size*size, 9): for each output cell, its 3x3 neighbours' indices in the padded grid."""
    padded = size + 2
    rows = []
    for y in range(size):
        for x in range(size):
            rows.append([(y + dy) * padded + (x + dx) for dy in range(3) for dx in range(3)])
    return torch.tensor(rows)


class LookupEncoder:
    """`BabyAIPolicy.encode` with conv1 as sums of precomputed table rows."""

    def __init__(self, obj: nn.Embedding, color: nn.Embedding, state: nn.Embedding, direction: nn.Embedding,
                 conv1: nn.Conv2d) -> None:
        with torch.no_grad():
            o, c, s = torch.meshgrid(torch.arange(N_OBJECTS), torch.arange(N_COLORS), torch.arange(N_STATES),
                                     indexing="ij")
            cells = torch.cat([obj.weight[o.flatten()], color.weight[c.flatten()], state.weight[s.flatten()]], -1)
            per_offset = torch.einsum("oikl,ni->klno", conv1.weight, cells).reshape(9, KINDS, -1)
            zero = per_offset.new_zeros(9, 1, per_offset.shape[-1])
            self.table = torch.cat([per_offset, zero], dim=1).reshape(9 * (KINDS + 1), -1)
            self.bias = conv1.bias.detach().clone() if conv1.bias is not None else None
            self.direction = direction.weight.detach().clone()
        self.positions = window_positions().to(self.table.device)
        self.offset_base = torch.arange(9, device=self.table.device) * (KINDS + 1)

    @staticmethod
    def applies_to(*modules: nn.Module) -> bool:
        """Only plain layers: a wrapped one (a LoRA conv, say) computes something else."""
        return all(type(m) in (nn.Embedding, nn.Conv2d) for m in modules)

    def __call__(self, image: torch.Tensor, direction: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 7, 7, 3) ints, (B,) ints -> conv1 features (B, C, 7, 7) and direction embeddings."""
        img = image.long()
        kind = (img[..., 0].clamp(0, N_OBJECTS - 1) * (N_COLORS * N_STATES)
                + img[..., 1].clamp(0, N_COLORS - 1) * N_STATES + img[..., 2].clamp(0, N_STATES - 1))
        b = kind.shape[0]
        padded = kind.new_full((b, 9, 9), EMPTY)
        padded[:, 1:8, 1:8] = kind
        index = padded.reshape(b, 81)[:, self.positions] + self.offset_base  # (B, 49, 9)
        out = F.embedding_bag(index.reshape(b * 49, 9), self.table, mode="sum")
        if self.bias is not None:
            out = out + self.bias
        spatial = torch.relu(out).reshape(b, 7, 7, -1).permute(0, 3, 1, 2)
        d = self.direction[direction.reshape(-1).long().clamp(0, self.direction.shape[0] - 1)]
        return spatial, d
