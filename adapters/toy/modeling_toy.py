"""The toy policy: obs encoder -> GRU -> (+ goal projection) -> action logits.

The goal enters *after* the recurrent encoder, so the encoder's outputs over a recorded
trajectory do not depend on the goal and can be cached (the engine's speed hook).
Goal coordinate 0 pushes "right", coordinate 1 pushes "left"; the rest are distractors.
"""

from __future__ import annotations

import torch
from goalbank.adapters.toy.configuration_toy import ToyPolicyConfig
from torch import nn

VOCAB = {  # the toy's "text encoder": fixed word vectors, averaged
    "right": [1.0, 0.0],
    "east": [0.45, 0.2],
    "left": [0.0, 1.0],
    "west": [0.25, 0.35],
}


class ToyPolicy(nn.Module):
    def __init__(self, cfg: ToyPolicyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        g = torch.Generator().manual_seed(cfg.seed)
        self.encoder = nn.Linear(cfg.max_length, cfg.hidden)
        self.gru = nn.GRUCell(cfg.hidden, cfg.hidden)
        self.head = nn.Linear(cfg.hidden, 3)
        self.goal_proj = nn.Linear(cfg.goal_dim, 3, bias=False)
        with torch.no_grad():
            for p in self.parameters():
                p.copy_(torch.randn(p.shape, generator=g) * 0.3)
            w = torch.zeros(3, cfg.goal_dim)  # coordinates 2.. are inert: the best goal is known
            w[:, 0] = torch.tensor([-2.0, 2.0, 0.0])  # actions: left, right, stay
            w[:, 1] = torch.tensor([2.0, -2.0, 0.0])
            self.goal_proj.weight.copy_(w)
            self.head.bias.copy_(torch.tensor([0.0, 0.0, -1.5]))

    def features(self, pos_onehot: torch.Tensor) -> torch.Tensor:
        """(N, T, L) one-hot positions -> (N, T, H) recurrent features (goal-independent)."""
        n, t, _ = pos_onehot.shape
        h = pos_onehot.new_zeros(n, self.cfg.hidden)
        x = torch.tanh(self.encoder(pos_onehot))
        out = []
        for i in range(t):
            h = self.gru(x[:, i], h)
            out.append(h)
        return torch.stack(out, dim=1)

    def step(
        self, pos_onehot: torch.Tensor, h: torch.Tensor, goal: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.gru(torch.tanh(self.encoder(pos_onehot)), h)
        return self.logits(h, goal), h

    def logits(self, feats: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.head(feats) + self.goal_proj(goal)
