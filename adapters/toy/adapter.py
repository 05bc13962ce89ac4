"""The toy family's adapter: every method of the protocol, in a few lines each."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any, ClassVar

import numpy as np
import torch
from goalbank.adapters.toy.configuration_toy import ToyPolicyConfig
from goalbank.adapters.toy.modeling_toy import VOCAB, ToyPolicy

from goalbank.errors import InvalidGoalError
from goalbank.protocol import (
    ActOutput,
    PolicyAdapter,
    TrajectoryBatch,
    reports_build_options,
    sample_categorical,
)


class ToyAdapter(PolicyAdapter):
    name = "toy"
    tuning_defaults: ClassVar[dict[str, Any]] = {
        "lr": 0.05,
        "rollouts": 200,
        "pairs": 40,
        "epochs": 40,
        "eval_episodes": 300,
        "preflight_episodes": 100,
    }

    def __init__(self, cfg: ToyPolicyConfig | None = None) -> None:
        self.cfg = cfg or ToyPolicyConfig()
        self.policy = ToyPolicy(self.cfg)

    @property
    def goal_shape(self) -> tuple[int, ...]:
        return (self.cfg.goal_dim,)

    def modules(self) -> Iterable[torch.nn.Module]:
        return [self.policy]

    def config(self) -> dict[str, Any]:
        return self.cfg.to_dict()

    def initial_goal(self, prompt: dict[str, Any]) -> torch.Tensor:
        if prompt.get("kind") != "text":
            raise InvalidGoalError("the toy adapter takes text prompts only")
        goal = torch.zeros(self.cfg.goal_dim)
        words = [w for w in prompt["text"].lower().split() if w in VOCAB]
        for w in words:
            goal[:2] += torch.tensor(VOCAB[w]) / len(words)
        return goal

    def preprocess(self, obs: Any) -> dict[str, np.ndarray]:
        onehot = np.zeros(self.cfg.max_length, dtype=np.float32)
        onehot[obs["pos"]] = 1.0
        return {"pos": onehot}

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return torch.zeros(batch_size, self.cfg.hidden, device=self.placement.device, dtype=self.placement.dtype)

    def reset_state(self, state: torch.Tensor, index: int) -> torch.Tensor:
        state = state.clone()
        state[index] = 0
        return state

    def act(
        self,
        obs: dict[str, np.ndarray],
        state: torch.Tensor,
        goal: torch.Tensor,
        generators: Sequence[torch.Generator] | None,
    ) -> ActOutput:
        p = self.placement
        logits, h = self.policy.step(p.inputs(obs["pos"]), state, p.goal(goal))
        action = sample_categorical(logits, generators)
        return ActOutput(actions={"action": action.cpu().numpy().astype(np.int64)}, state=h)

    def env_action(self, actions: dict[str, np.ndarray], index: int) -> int:
        return int(actions["action"][index])

    def goal_independent_features(self, batch: TrajectoryBatch) -> torch.Tensor:
        return self.policy.features(self.placement.inputs(batch.obs["pos"]))

    def log_probs(
        self, batch: TrajectoryBatch, goal: torch.Tensor, features: Any | None = None
    ) -> torch.Tensor:
        feats = features if features is not None else self.goal_independent_features(batch)
        logp = torch.log_softmax(self.policy.logits(feats, self.placement.goal(goal)).float(), dim=-1)
        actions = batch.actions["action"].to(logp.device).long()
        return logp.gather(-1, actions.unsqueeze(-1)).squeeze(-1)


@reports_build_options
def load_adapter(spec: Any = None, **options: Any) -> ToyAdapter:
    return ToyAdapter(ToyPolicyConfig(**options))
