"""What one optimisation trains: the goal (PGT) or the policy's weights (a baseline).

The optimiser, checkpoint selection and the validation gate are written once, against this
small interface, so PGT and the full fine-tuning baseline differ only in the object they are
given, never in how they are selected, gated or stopped (a fair comparison by construction).

A *snapshot* is what a checkpoint holds: a goal tensor, or a copy of the trained weights.
`acting(snapshot)` yields the (adapter, goal) that behave as that checkpoint, for rollouts.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

import torch

from goalbank.config import TuneConfig
from goalbank.errors import GoalbankError, InvalidGoalError
from goalbank.logprobs import TrajectoryLogProbs
from goalbank.protocol import PolicyAdapter
from goalbank.records import goal_sha256


class Trainable(Protocol):
    """The parameters one optimisation moves, and how to act as any of its checkpoints."""

    use_feature_cache: bool

    def parameters(self) -> list[torch.Tensor]: ...
    def logps(self, lp: TrajectoryLogProbs) -> torch.Tensor: ...
    def reference_logps(self, lp: TrajectoryLogProbs) -> torch.Tensor: ...
    def check_gradients(self) -> None: ...
    def after_step(self) -> None: ...
    def penalty(self) -> torch.Tensor | None: ...  # a regulariser added to the loss (continual baselines)
    def snapshot(self) -> Any: ...
    def reference(self) -> Any: ...
    def resume_from(self, snapshot: Any) -> None: ...
    def describe(self) -> dict[str, float]: ...
    def key(self, snapshot: Any) -> str: ...
    def acting(self, snapshot: Any) -> contextlib.AbstractContextManager[tuple[PolicyAdapter, torch.Tensor]]: ...


def freeze(adapter: PolicyAdapter) -> list[torch.nn.Parameter]:
    """Put every policy module in eval mode with no parameter requiring grad."""
    params = []
    for m in adapter.modules():
        m.eval()
        for p in m.parameters():
            p.requires_grad_(False)
            p.grad = None
            params.append(p)
    return params


def assert_goal_only(params: Sequence[torch.nn.Parameter], goal: torch.Tensor) -> None:
    """The frozen-policy contract: no weight got a gradient, and the goal did."""
    leaked = [p for p in params if p.requires_grad or p.grad is not None]
    if leaked:
        raise GoalbankError(
            f"{len(leaked)} policy parameter(s) require or received a gradient; the policy must stay frozen",
            hint="the adapter's log_probs must not enable grad on its weights",
        )
    if goal.grad is None:
        raise GoalbankError(
            "the goal received no gradient: the adapter's log-probs do not depend on the goal",
            hint="check that log_probs feeds `goal` into the policy",
        )


def _cos(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(torch.nn.functional.cosine_similarity(a.reshape(1, -1).double(), b.reshape(1, -1).double()))


class GoalTrainable:
    """PGT: the goal alone is trained from g_ref; every policy weight stays frozen."""

    use_feature_cache = True

    def __init__(self, adapter: PolicyAdapter, g_ref: torch.Tensor, cfg: TuneConfig) -> None:
        self.adapter, self.cfg = adapter, cfg
        self.g_ref = g_ref.detach().to(adapter.goal_dtype).clone()
        if tuple(self.g_ref.shape) != tuple(adapter.goal_shape):
            raise InvalidGoalError(
                f"goal shape {tuple(self.g_ref.shape)} does not match the policy's {adapter.goal_shape}"
            )
        self.frozen = freeze(adapter)
        # the trained goal lives on the policy's device (a float32 master); snapshots come back
        # to the CPU, where the bank, run folders and rollout records keep them
        self.goal = self.g_ref.to(adapter.placement.device).clone().requires_grad_(True)
        self.ref_norm = float(self.g_ref.norm())

    def parameters(self) -> list[torch.Tensor]:
        return [self.goal]

    def logps(self, lp: TrajectoryLogProbs) -> torch.Tensor:
        return lp(self.goal)

    def reference_logps(self, lp: TrajectoryLogProbs) -> torch.Tensor:
        with torch.no_grad():
            return lp(self.g_ref)

    def check_gradients(self) -> None:
        assert_goal_only(self.frozen, self.goal)

    def penalty(self) -> torch.Tensor | None:
        return None

    def after_step(self) -> None:
        """Optional projection onto the goal manifold, then the optional trust region."""
        with torch.no_grad():
            g_ref = self.g_ref.to(self.goal.device)
            if self.cfg.project:
                self.goal.copy_(self.adapter.project_goal(self.goal, g_ref))
            if self.cfg.trust_region is not None:
                d = self.goal - g_ref
                limit = self.cfg.trust_region * self.ref_norm
                if float(d.norm()) > limit:
                    self.goal.copy_(g_ref + d * (limit / float(d.norm())))

    def snapshot(self) -> torch.Tensor:
        return self.goal.detach().cpu().clone()

    def reference(self) -> torch.Tensor:
        return self.g_ref

    def resume_from(self, snapshot: torch.Tensor) -> None:
        """Continue optimising from `snapshot` (the loss's reference stays g_ref)."""
        self.goal = snapshot.detach().to(self.adapter.placement.device).clone().requires_grad_(True)

    def describe(self) -> dict[str, float]:
        g = self.goal.detach().cpu()
        return {
            "goal/norm": float(g.norm()),
            "goal/norm_ratio": float(g.norm()) / self.ref_norm if self.ref_norm > 0 else float("nan"),
            "goal/cos_ref": _cos(g, self.g_ref),
        }

    def key(self, snapshot: torch.Tensor) -> str:
        return goal_sha256(snapshot)

    @contextlib.contextmanager
    def acting(self, snapshot: torch.Tensor) -> Iterator[tuple[PolicyAdapter, torch.Tensor]]:
        yield self.adapter, snapshot


class PolicyWeightsTrainable:
    """Full fine-tuning: every policy weight is trained with the goal fixed, and the policy as
    it was before this optimisation is the DPO reference (the paper's fine-tuning baselines)."""

    use_feature_cache = False  # features depend on the weights being trained

    def __init__(self, adapter: PolicyAdapter, goal: torch.Tensor,
                 params: list[torch.nn.Parameter] | None = None) -> None:
        """`params`: the weights to train (default all of them; a PEFT baseline passes its own)."""
        self.adapter = adapter
        self.goal = goal.detach().to(adapter.goal_dtype)
        self.reference_adapter = copy.deepcopy(adapter)
        every = [p for m in adapter.modules() for p in m.parameters()]
        self.params = every if params is None else list(params)
        chosen = {id(p) for p in self.params}
        for m in adapter.modules():
            m.train(False)  # no dropout; gradients still flow
        for p in every:
            p.requires_grad_(id(p) in chosen)
        self.start = self.snapshot()

    def parameters(self) -> list[torch.Tensor]:
        return list(self.params)

    def logps(self, lp: TrajectoryLogProbs) -> torch.Tensor:
        return lp(self.goal)

    def reference_logps(self, lp: TrajectoryLogProbs) -> torch.Tensor:
        with torch.no_grad():
            return lp(self.goal, adapter=self.reference_adapter)

    def check_gradients(self) -> None:
        if all(p.grad is None for p in self.params):
            raise GoalbankError("no policy weight received a gradient", hint="check the adapter's log_probs")

    def after_step(self) -> None:
        return None

    def penalty(self) -> torch.Tensor | None:
        return None

    def snapshot(self) -> list[torch.Tensor]:
        return [p.detach().clone() for p in self.params]

    def reference(self) -> list[torch.Tensor]:
        return self.start

    def resume_from(self, snapshot: list[torch.Tensor]) -> None:
        self.load(snapshot)

    def describe(self) -> dict[str, float]:
        delta = sum(float((p.detach() - s).pow(2).sum()) for p, s in zip(self.params, self.start, strict=True))
        return {"weights/delta_norm": delta**0.5}

    def key(self, snapshot: list[torch.Tensor]) -> str:
        h = hashlib.sha256()
        for t in snapshot:
            h.update(goal_sha256(t).encode())
        return h.hexdigest()

    def load(self, snapshot: list[torch.Tensor]) -> None:
        with torch.no_grad():
            for p, v in zip(self.params, snapshot, strict=True):
                p.copy_(v)
        self.adapter.forget_fingerprint()

    @contextlib.contextmanager
    def acting(self, snapshot: list[torch.Tensor]) -> Iterator[tuple[PolicyAdapter, torch.Tensor]]:
        current = self.snapshot()
        self.load(snapshot)
        try:
            yield self.adapter, self.goal
        finally:
            self.load(current)

    def finish(self, snapshot: list[torch.Tensor]) -> None:
        """Keep `snapshot` as the policy's weights and freeze them again."""
        self.load(snapshot)
        for p in self.params:
            p.requires_grad_(False)
            p.grad = None


__all__ = ["GoalTrainable", "PolicyWeightsTrainable", "Trainable", "assert_goal_only", "freeze"]
