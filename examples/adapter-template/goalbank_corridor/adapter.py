"""The corridor policy behind goalbank's `PolicyAdapter` protocol, a few lines per method."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import fields
from typing import Any, ClassVar

import numpy as np
import torch

from goalbank.errors import GoalbankError, InvalidGoalError
from goalbank.protocol import (
    ActOutput,
    PolicyAdapter,
    TrajectoryBatch,
    reports_build_options,
    sample_categorical,
)
from goalbank_corridor.configuration_corridor import CorridorPolicyConfig
from goalbank_corridor.modeling_corridor import WORDS, CorridorPolicy


class CorridorAdapter(PolicyAdapter):
    name: ClassVar[str] = "corridor"  # the Family's name
    # Feed-forward: no memory between steps, so no `reset_state`. A recurrent policy leaves this
    # False and implements `reset_state(state, index)` to clear slot `index` between episodes.
    stateless: ClassVar[bool] = True
    tuning_defaults: ClassVar[dict[str, Any]] = {"lr": 0.05, "pairs": 20, "epochs": 20}

    def __init__(self, cfg: CorridorPolicyConfig | None = None) -> None:
        self.cfg = cfg or CorridorPolicyConfig()
        self.policy = CorridorPolicy(self.cfg)

    @property
    def goal_shape(self) -> tuple[int, ...]:
        return (self.cfg.goal_dim,)

    def modules(self) -> Iterable[torch.nn.Module]:
        return [self.policy]

    def config(self) -> dict[str, Any]:
        return self.cfg.to_dict()

    def initial_goal(self, prompt: dict[str, Any]) -> torch.Tensor:
        """The prompt's words, averaged in a fixed word-vector table (a stand-in text encoder)."""
        if prompt.get("kind") != "text":
            raise InvalidGoalError("the corridor adapter takes text prompts only")
        goal = torch.zeros(self.cfg.goal_dim)
        words = [w for w in prompt["text"].lower().split() if w in WORDS]
        for w in words:
            goal[:2] += torch.tensor(WORDS[w]) / len(words)
        return goal

    def preprocess(self, obs: Any) -> dict[str, np.ndarray]:
        onehot = np.zeros(self.cfg.max_length, dtype=np.float32)
        onehot[obs["pos"]] = 1.0
        return {"pos": onehot}

    def initial_state(self, batch_size: int) -> None:
        return None

    def act(
        self,
        obs: dict[str, np.ndarray],
        state: Any,
        goal: torch.Tensor,
        generators: Sequence[torch.Generator] | None,
    ) -> ActOutput:
        with torch.no_grad():
            logits = self.policy.logits(self.policy.features(torch.from_numpy(obs["pos"])), goal)
        action = sample_categorical(logits, generators)  # one RNG per env slot
        return ActOutput(actions={"action": action.numpy().astype(np.int64)}, state=None)

    def env_action(self, actions: dict[str, np.ndarray], index: int) -> int:
        return int(actions["action"][index])

    def goal_independent_features(self, batch: TrajectoryBatch) -> torch.Tensor:
        return self.policy.features(batch.obs["pos"])

    def log_probs(
        self, batch: TrajectoryBatch, goal: torch.Tensor, features: Any | None = None
    ) -> torch.Tensor:
        feats = features if features is not None else self.goal_independent_features(batch)
        logp = torch.log_softmax(self.policy.logits(feats, goal), dim=-1)
        return logp.gather(-1, batch.actions["action"].long().unsqueeze(-1)).squeeze(-1)


@reports_build_options
def load_adapter(spec: Any = None, **options: Any) -> CorridorAdapter:
    """The family's adapter factory: `goalbank tune TASK -O key=value` passes `options`."""
    allowed = {f.name for f in fields(CorridorPolicyConfig)} - {"type"}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise GoalbankError(
            f"unknown corridor option {unknown[0]!r}", hint=f"options: {', '.join(sorted(allowed))}"
        )
    return CorridorAdapter(CorridorPolicyConfig(**options))
