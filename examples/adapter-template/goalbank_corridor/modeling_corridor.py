"""The frozen policy: position -> MLP features, plus a projection of the goal -> action logits.

The goal enters after the observation encoder, so the encoder's output over recorded
trajectories does not depend on the goal and is computed once per trajectory set (the
adapter's `goal_independent_features`). Goal coordinate 0 pushes right, 1 pushes left.
"""

from __future__ import annotations

import torch
from torch import nn

from goalbank_corridor.configuration_corridor import CorridorPolicyConfig

WORDS = {"right": (1.0, 0.0), "east": (0.4, 0.2), "left": (0.0, 1.0), "west": (0.2, 0.4)}


class CorridorPolicy(nn.Module):
    def __init__(self, cfg: CorridorPolicyConfig) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(cfg.seed)
        self.encoder = nn.Sequential(nn.Linear(cfg.max_length, cfg.hidden), nn.Tanh())
        self.head = nn.Linear(cfg.hidden, 3)
        self.goal_proj = nn.Linear(cfg.goal_dim, 3, bias=False)
        with torch.no_grad():
            for p in self.parameters():
                p.copy_(torch.randn(p.shape, generator=g) * 0.3)
            w = torch.zeros(3, cfg.goal_dim)  # actions: left, right, stay
            w[:, 0] = torch.tensor([-2.0, 2.0, 0.0])
            w[:, 1] = torch.tensor([2.0, -2.0, 0.0])
            self.goal_proj.weight.copy_(w)
            self.head.bias.copy_(torch.tensor([0.0, 0.0, -1.5]))

    def features(self, pos_onehot: torch.Tensor) -> torch.Tensor:
        """(..., L) one-hot positions -> (..., H): the goal-independent part."""
        return self.encoder(pos_onehot)

    def logits(self, features: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.head(features) + self.goal_proj(goal)
