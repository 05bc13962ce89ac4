"""Preference losses over the goal g of a frozen policy (DPO, IPO, SLiC-HF, and BC as a baseline).

Every function takes per-pair *sequence* log-probs, shape (P,): `pc`/`pr` are the chosen/rejected
trajectories under the current goal g (these carry the gradient), `rc`/`rr` the same trajectories under
g_ref (constants computed once per iteration). All losses share the paper's core logit
h = (pc - rc) - (pr - rr) (eq. h_def); they differ only in the surrogate applied to it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from goalbank.config import IPO_TAU_PER_BETA, LOSS_NAMES, LossConfig, LossName, ipo_tau_from_beta
from goalbank.errors import GoalbankError


def sequence_logps(step_logps: Tensor, mask: Tensor, normalize: bool) -> Tensor:
    """Sum (or mean, if `normalize`) per-step log-probs over the valid steps of each trajectory.

    Padding is excluded with `where`, not a multiply, so -inf/NaN in padded slots cannot leak in.
    Length normalisation exists because a 64-step loser otherwise dominates a 3-step winner
    (pitfall 3); zero-length rows give 0 rather than NaN.
    """
    if step_logps.ndim != 2 or tuple(mask.shape) != tuple(step_logps.shape):
        raise GoalbankError(
            f"step_logps must be (N, T) with a mask of the same shape; got {tuple(step_logps.shape)} "
            f"and {tuple(mask.shape)}",
            hint="pad trajectories to a common length T and pass a boolean mask marking the real steps",
        )
    valid = mask.to(torch.bool)
    summed = torch.where(valid, step_logps, torch.zeros_like(step_logps)).sum(dim=-1)
    if not normalize:
        return summed
    lengths = valid.sum(dim=-1).clamp(min=1).to(summed.dtype)
    return summed / lengths


def _logit(pc: Tensor, pr: Tensor, rc: Tensor, rr: Tensor) -> Tensor:
    return (pc - rc) - (pr - rr)


def dpo_loss(pc: Tensor, pr: Tensor, rc: Tensor, rr: Tensor, beta: float) -> Tensor:
    """Per-pair DPO loss -log sigmoid(beta * h); logsigmoid keeps large |h| finite."""
    return -F.logsigmoid(beta * _logit(pc, pr, rc, rr))


def ipo_loss(pc: Tensor, pr: Tensor, rc: Tensor, rr: Tensor, tau: float) -> Tensor:
    """Per-pair IPO loss tau * (h - 1/(2 tau))^2 (paper eq. ipo_sampled).

    Unlike DPO it does not reward pushing h to infinity, which is the collapse of pitfall 2.
    """
    return tau * (_logit(pc, pr, rc, rr) - 1.0 / (2.0 * tau)) ** 2


def slic_loss(pc: Tensor, pr: Tensor, ref_traj_logps: Tensor, delta: float, lam: float) -> Tensor:
    """Scalar SLiC-HF loss: mean hinge max(0, delta - pc + pr) + lam * mean(-ref_traj_logps).

    The hinge uses current-goal log-probs directly (no reference ratio); closeness to g_ref comes from
    the cross-entropy on `ref_traj_logps`, the *current-goal* log-probs of trajectories sampled under
    g_ref, which equals a reverse KL to the reference up to a constant (paper eq. slic_full).
    """
    hinge = torch.clamp(delta - pc + pr, min=0.0).mean()
    return hinge + lam * (-ref_traj_logps).mean()


def bc_loss(pc: Tensor) -> Tensor:
    """Scalar behaviour-cloning loss on winners only: the baseline PGT has to beat."""
    return (-pc).mean()


def _check_pair_tensors(**tensors: Tensor) -> int:
    shapes = {k: tuple(v.shape) for k, v in tensors.items()}
    first = next(iter(shapes.values()))
    if len(first) != 1 or first[0] == 0 or any(s != first for s in shapes.values()):
        raise GoalbankError(
            f"per-pair log-probs must all be non-empty 1-D tensors of the same length; got {shapes}",
            hint="reduce step log-probs with sequence_logps first, one value per pair",
        )
    for k, v in tensors.items():
        if not bool(torch.isfinite(v.detach()).all()):
            raise GoalbankError(
                f"{k} contains NaN or infinite log-probs",
                hint="a recorded action has zero probability under the policy, or padding was summed in; "
                "check the action encoding and pass the padding mask to sequence_logps",
            )
    return first[0]


def preference_loss(
    cfg: LossConfig,
    pc: Tensor,
    pr: Tensor,
    rc: Tensor,
    rr: Tensor,
    ref_traj_logps: Tensor | None = None,
) -> tuple[Tensor, dict[str, float]]:
    """The scalar loss selected by `cfg`, plus TRL-named metrics (python floats, no grad).

    Reward metrics use beta for every loss, bc included: how far winners and losers move relative to
    g_ref is the quantity to watch for collapse (pitfall 2) whatever the objective.
    """
    _check_pair_tensors(pc=pc, pr=pr, rc=rc, rr=rr)
    if cfg.name == "dpo":
        loss = dpo_loss(pc, pr, rc, rr, cfg.beta).mean()
    elif cfg.name == "ipo":
        loss = ipo_loss(pc, pr, rc, rr, cfg.tau).mean()
    elif cfg.name == "slic":
        if ref_traj_logps is None:
            raise GoalbankError(
                "the slic loss needs ref_traj_logps",
                hint="pass the current-goal log-probs of the rollouts sampled under g_ref, "
                "or choose loss dpo or ipo, which need no extra input",
            )
        if ref_traj_logps.ndim != 1 or ref_traj_logps.numel() == 0:
            raise GoalbankError(
                f"ref_traj_logps must be a non-empty 1-D tensor, got shape {tuple(ref_traj_logps.shape)}",
                hint="pass one sequence log-prob per reference trajectory",
            )
        loss = slic_loss(pc, pr, ref_traj_logps, cfg.slic_delta, cfg.slic_lambda)
    else:
        loss = bc_loss(pc)

    with torch.no_grad():
        chosen = cfg.beta * (pc.detach() - rc.detach())
        rejected = cfg.beta * (pr.detach() - rr.detach())
        metrics = {
            "loss": float(loss.detach()),
            "rewards/chosen": float(chosen.mean()),
            "rewards/rejected": float(rejected.mean()),
            "rewards/accuracies": float((chosen > rejected).float().mean()),
            "rewards/margins": float((chosen - rejected).mean()),
            "logps/chosen": float(pc.detach().mean()),
            "logps/rejected": float(pr.detach().mean()),
        }
    return loss, metrics


__all__ = [
    "IPO_TAU_PER_BETA",
    "LOSS_NAMES",
    "LossConfig",
    "LossName",
    "bc_loss",
    "dpo_loss",
    "ipo_loss",
    "ipo_tau_from_beta",
    "preference_loss",
    "sequence_logps",
    "slic_loss",
]
