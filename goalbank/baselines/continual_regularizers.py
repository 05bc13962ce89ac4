"""Continual-learning baselines on full fine-tuning (the paper's CL table): EWC, experience
replay (ER) and knowledge distillation (KD), beside naive sequential fine-tuning (NCL).

Each keeps a memory of the tasks learned so far and adds one term to the current task's
preference loss (`Trainable.penalty`); everything else is `finetune_stage`'s shared protocol.

* EWC (Kirkpatrick et al. 2017): λ/2 Σ_k Σ_i F_k,i (θ_i - θ*_k,i)², with F_k the diagonal empirical
  Fisher of task k's trajectory log-likelihood at the weights θ*_k it ended with;
* ER: λ × the same preference loss on the stored pairs of earlier tasks (with their goals),
  against the policy at the start of the current stage;
* KD: λ × the mean over the earlier tasks' stored episodes of the squared difference between the
  episode's length-normalised log-prob of its recorded actions under the current policy and
  under the policy at the start of the stage (the teacher): a sampled distillation on the
  actions the old task's policy took, at episode level (per-step changes can cancel inside it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from goalbank.config import TuneConfig
from goalbank.logprobs import TrajectoryLogProbs
from goalbank.losses import preference_loss
from goalbank.pairs import Pairs
from goalbank.protocol import PolicyAdapter, Trajectory
from goalbank.trainables import PolicyWeightsTrainable

CL_METHODS: tuple[str, ...] = ("ncl", "ewc", "er", "kd")


@dataclass
class TaskMemory:
    """What a regulariser keeps of one learned task."""

    goal: torch.Tensor
    trajectories: list[Trajectory]  # a bounded sample of the task's rollouts
    pairs: Pairs | None = None  # over `trajectories` (ER)
    weights: list[torch.Tensor] = field(default_factory=list)  # θ*_k (EWC)
    fisher: list[torch.Tensor] = field(default_factory=list)  # F_k (EWC)


def diagonal_fisher(adapter: PolicyAdapter, params: list[torch.nn.Parameter], goal: torch.Tensor,
                    trajectories: list[Trajectory], chunk: int) -> list[torch.Tensor]:
    """Mean over trajectories of the squared gradient of each one's summed log-likelihood."""
    fisher = [torch.zeros_like(p) for p in params]
    lp = TrajectoryLogProbs(adapter, trajectories, chunk, normalize=False, use_cache=False)
    for i in range(len(trajectories)):
        grads = torch.autograd.grad(lp(goal)[i], params, allow_unused=True)
        for f, g in zip(fisher, grads, strict=True):
            if g is not None:
                f += g.detach() ** 2 / len(trajectories)
    return fisher


class RegularizedWeightsTrainable(PolicyWeightsTrainable):
    """Full fine-tuning plus one continual-learning term over the earlier tasks in `memory`."""

    def __init__(self, adapter: PolicyAdapter, goal: torch.Tensor, method: str, strength: float,
                 memory: list[TaskMemory], cfg: TuneConfig) -> None:
        super().__init__(adapter, goal)
        self.method, self.strength, self.memory, self.cfg = method, strength, memory, cfg
        self.old: list[tuple[TaskMemory, TrajectoryLogProbs, torch.Tensor]] = []
        if method in ("er", "kd"):
            for m in memory:  # the teacher's (reference policy's) log-probs, once per stage
                normalize = True if method == "kd" else cfg.loss_config().length_normalize  # ER: the task loss's own
                lp = TrajectoryLogProbs(adapter, m.trajectories, cfg.logp_batch, normalize=normalize, use_cache=False)
                with torch.no_grad():
                    self.old.append((m, lp, lp(m.goal, adapter=self.reference_adapter)))

    def penalty(self) -> torch.Tensor | None:
        if self.method == "ncl" or not self.memory:
            return None
        if self.method == "ewc":
            terms = [(f * (p - w) ** 2).sum() for m in self.memory for p, w, f in zip(self.params, m.weights, m.fisher,
                                                                                       strict=True)]  # fmt: skip
            return self.strength * 0.5 * torch.stack(terms).sum()
        losses = []
        for m, lp, ref in self.old:
            cur = lp(m.goal)
            if self.method == "kd":
                losses.append(((cur - ref) ** 2).mean())
            elif m.pairs is not None and len(m.pairs):
                c, r = list(m.pairs.chosen), list(m.pairs.rejected)
                loss, _ = preference_loss(self.cfg.loss_config(), cur[c], cur[r], ref[c], ref[r])
                losses.append(loss)
        return self.strength * torch.stack(losses).mean() if losses else None


def remember(adapter: PolicyAdapter, goal: torch.Tensor, trajectories: list[Trajectory], pairs: Pairs,
             method: str, cfg: TuneConfig, keep: int = 64) -> TaskMemory | None:
    """What `method` keeps of a task just learned (None for NCL, which keeps nothing)."""
    if method == "ncl":
        return None
    used: list[int] = []  # whole pairs, in the order drawn, until `keep` episodes are stored
    for c, r in zip(pairs.chosen, pairs.rejected, strict=True):
        new = [t for t in dict.fromkeys((c, r)) if t not in used]
        if len(used) + len(new) > keep:
            break
        used += new
    index = {t: i for i, t in enumerate(used)}
    kept = [trajectories[i] for i in used]
    both = [(c, r) for c, r in zip(pairs.chosen, pairs.rejected, strict=True) if c in index and r in index]
    kept_pairs = Pairs(tuple(index[c] for c, _ in both), tuple(index[r] for _, r in both), pairs.mode,
                       pairs.n_candidates_chosen, pairs.n_candidates_rejected)
    mem = TaskMemory(goal.detach().clone(), kept, kept_pairs)
    if method == "ewc":
        params = [p for m in adapter.modules() for p in m.parameters()]
        for p in params:
            p.requires_grad_(True)
        mem.weights = [p.detach().clone() for p in params]
        mem.fisher = diagonal_fisher(adapter, params, goal, kept, cfg.logp_batch)
        for p in params:
            p.requires_grad_(False)
    return mem


def factory(method: str, strength: float, memory: list[TaskMemory], cfg: TuneConfig) -> Any:
    """For `finetune_stage`: a trainable that adds `method`'s term over `memory`."""
    return lambda adapter, goal: RegularizedWeightsTrainable(adapter, goal, method, strength, memory, cfg)


__all__ = ["CL_METHODS", "RegularizedWeightsTrainable", "TaskMemory", "diagonal_fisher", "factory", "remember"]
