"""The embedded-default policy: grid embedding -> conv -> FiLM(goal) -> conv -> GRU -> head.

The goal (the instruction's text embedding) enters right after the goal-independent
observation encoder (embedding + first conv). Over a recorded trajectory that encoder's
output does not depend on the goal, so the engine computes it once per trajectory set and
each tuning epoch runs only the goal-dependent rest. (A variant with the goal entering after
the GRU learned to ignore its goal under behaviour cloning: late fusion is too weak here.)
"""

from __future__ import annotations

import torch
from goalbank.adapters.babyai.configuration_babyai import BabyAIPolicyConfig
from goalbank.adapters.babyai.lookup_encoder import LookupEncoder
from torch import nn

N_OBJECTS, N_COLORS, N_STATES, N_DIRS = 11, 6, 3, 4


class BabyAIPolicy(nn.Module):
    def __init__(self, cfg: BabyAIPolicyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        e, c, h, g = cfg.embed, cfg.conv, cfg.hidden, cfg.goal_dim
        self.obj = nn.Embedding(N_OBJECTS, e)
        self.color = nn.Embedding(N_COLORS, e)
        self.state = nn.Embedding(N_STATES, e)
        self.dir = nn.Embedding(N_DIRS, e)
        self.conv1 = nn.Conv2d(3 * e, c, 3, padding=1)
        self.film1 = nn.Linear(g, 2 * c)
        self.conv2 = nn.Conv2d(c, c, 3, padding=1)
        self.film2 = nn.Linear(g, 2 * c)
        self.fc = nn.Linear(c * 7 * 7 + e, h)
        self.gru = nn.GRU(h, h, batch_first=True)
        self.out1 = nn.Linear(h + g, h)
        self.out2 = nn.Linear(h, cfg.n_actions)

    # --- goal-independent ---------------------------------------------------------------
    def encode(self, image: torch.Tensor, direction: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., 7, 7, 3) ints, (...) ints -> conv1 features (..., C, 7, 7) and direction embeddings."""
        lead = image.shape[:-3]
        img = image.reshape(-1, 7, 7, 3).long()
        x = torch.cat(
            [
                self.obj(img[..., 0].clamp(0, N_OBJECTS - 1)),
                self.color(img[..., 1].clamp(0, N_COLORS - 1)),
                self.state(img[..., 2].clamp(0, N_STATES - 1)),
            ],
            dim=-1,
        )
        x = torch.relu(self.conv1(x.permute(0, 3, 1, 2)))
        d = self.dir(direction.reshape(-1).long().clamp(0, N_DIRS - 1))
        return x.reshape(*lead, *x.shape[1:]), d.reshape(*lead, -1)

    # --- goal-dependent -----------------------------------------------------------------
    def fuse(self, spatial: torch.Tensor, d: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """FiLM the conv features with the goal; -> per-frame GRU inputs (..., H).

        `goal` is (G,) for one goal shared by the batch, or (N, G) for one goal per row."""
        lead = spatial.shape[:-3]
        x = spatial.reshape(-1, *spatial.shape[-3:])
        gb = (
            goal.reshape(1, -1)
            if goal.dim() == 1
            else goal.repeat_interleave(x.shape[0] // goal.shape[0], dim=0)
        )
        a1, b1 = self.film1(gb).chunk(2, dim=-1)
        x = torch.relu(x * (1 + a1[..., None, None]) + b1[..., None, None])
        a2, b2 = self.film2(gb).chunk(2, dim=-1)
        x = torch.relu(self.conv2(x) * (1 + a2[..., None, None]) + b2[..., None, None])
        x = torch.cat([x.flatten(1), d.reshape(-1, d.shape[-1])], dim=-1)
        return torch.relu(self.fc(x)).reshape(*lead, -1)

    def head(self, h: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        gb = (
            goal.reshape(*([1] * (h.dim() - 1)), -1).expand(*h.shape[:-1], -1)
            if goal.dim() == 1
            else goal.reshape(goal.shape[0], *([1] * (h.dim() - 2)), -1).expand(*h.shape[:-1], -1)
        )
        return self.out2(torch.relu(self.out1(torch.cat([h, gb], dim=-1))))

    def sequence_logits(self, spatial: torch.Tensor, d: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(N, T, C, 7, 7), (N, T, E), goal -> (N, T, A) logits, recurrent over T."""
        x = self.fuse(spatial, d, goal)
        return self.head(self.gru(x)[0], goal)

    def packed_log_probs(self, spatial: torch.Tensor, d: torch.Tensor, frame_index: torch.Tensor,
                         goal: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """`sequence_logits` followed by the log-prob of `actions` for a padded batch (`mask`,
        (N, T), True on a prefix of each row); padded steps get 0.

        `spatial`, `d` are the encoder's output for the batch's *distinct* real frames and
        `frame_index` (R,) maps each real frame (in `mask` order) to its row there: the
        per-frame layers run once per distinct frame (a failing agent revisits the same view
        often: 1.5x fewer frames on a poor prompt's pairs). The GRU runs over the padded batch:
        on CPU its fused kernel is faster than a packed sequence (benchmarks/tuning_epoch.py)."""
        n, t = mask.shape
        rows = torch.arange(n, device=mask.device).unsqueeze(1).expand(n, t)[mask]
        if goal.dim() == 1:  # one goal: identical frames give identical features
            x_real = self.fuse(spatial, d, goal)[frame_index]  # (R, H)
            per_frame = goal
        else:  # one goal per row: the same frame under two goals differs
            per_frame = goal[rows]
            x_real = self.fuse(spatial[frame_index], d[frame_index], per_frame)
        x = x_real.new_zeros(n, t, x_real.shape[-1]).index_put((mask.nonzero(as_tuple=True)), x_real)
        out = self.gru(x)[0]  # causal: the zeros after a row's last real step never reach its real outputs
        logits = self.head(out[mask], per_frame)  # (R, A)
        logp = torch.log_softmax(logits, dim=-1).gather(-1, actions[mask].long().unsqueeze(-1)).squeeze(-1)
        return logp.new_zeros(n, t).index_put(mask.nonzero(as_tuple=True), logp)

    def step(
        self,
        image: torch.Tensor,
        direction: torch.Tensor,
        h: torch.Tensor,
        goal: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step for B envs: logits (B, A) and the new state (1, B, H)."""
        return self.recur(self.frame_features(image, direction, goal), h, goal)

    def frame_features(self, image: torch.Tensor, direction: torch.Tensor, goal: torch.Tensor,
                       encoder: LookupEncoder | None = None) -> torch.Tensor:
        """The per-frame GRU inputs (B, H): a function of the frame and the goal alone, so a
        rollout may reuse them for a view it has seen before (adapters/babyai/view_memo.py)."""
        spatial, d = (encoder or self.encode)(image, direction)
        return self.fuse(spatial, d, goal)

    def lookup_encoder(self) -> LookupEncoder | None:
        """`encode` as table lookups from the current weights (None if a layer is wrapped)."""
        layers = (self.obj, self.color, self.state, self.dir, self.conv1)
        return LookupEncoder(*layers) if LookupEncoder.applies_to(*layers) else None

    def recur(self, x: torch.Tensor, h: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One recurrent step from per-frame inputs (B, H): logits (B, A) and the state (1, B, H)."""
        out, h = self.gru(x.unsqueeze(1), h)
        return self.head(out[:, 0], goal), h
