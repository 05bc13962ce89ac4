"""The inner loop: full-batch Adam on a preference loss, with the safeguards PGT needs.

One call minimises the paper's Eq. 1 over whatever a `Trainable` exposes (the goal, or a
baseline's weights) and keeps:

* held-out pairs, and the best snapshot on their loss (the official code's selection);
* evenly spaced checkpoints, for selection by rollouts on validation seeds (goalbank.stages);
* early stopping (`patience`) and collapse detection (winners' per-step log-prob falling);
* per-epoch metrics with TRL's names, plus the trainable's own (|g|, cos(g, g_ref)).

`tune_offline` is the public entry point for trajectories and pairs collected elsewhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from goalbank.config import TuneConfig
from goalbank.errors import GoalbankError
from goalbank.logprobs import TrajectoryLogProbs
from goalbank.losses import preference_loss
from goalbank.pairs import Pairs
from goalbank.progress import bar
from goalbank.protocol import PolicyAdapter, Trajectory
from goalbank.records import RolloutSet
from goalbank.streaming import StreamedLogProbs
from goalbank.threads import deterministic_kernels
from goalbank.trainables import GoalTrainable, Trainable

#: Why an optimisation ended (also printed by `goalbank tune`; see docs/tasks.md).
STOP_REASONS = {
    "max_epochs": "ran all its epochs",
    "early_stop": "held-out loss stopped improving (patience)",
    "collapse": "winners became much less likely (collapse guard)",
    "non_finite_loss": "the loss became NaN or infinite",
}


@dataclass
class OptimizeResult:
    best: Any  # the snapshot with the best held-out loss (a goal tensor for PGT)
    best_epoch: int  # 0 means the reference itself was best on held-out pairs
    stop_reason: str
    history: list[dict[str, float]]
    n_train_pairs: int
    n_heldout_pairs: int
    checkpoints: dict[int, Any] = field(default_factory=dict)  # epoch -> snapshot (0 = reference)
    best_score: float = math.inf  # the held-out loss (or training loss without held-out pairs) of `best`

    @property
    def goal(self) -> Any:
        """The best snapshot, named for the common case of tuning a goal."""
        return self.best

    def extended(self, more: OptimizeResult) -> OptimizeResult:
        """This run followed by `more` (which continued from this run's last checkpoint)."""
        take = more.best_score < self.best_score - 1e-9
        return OptimizeResult(
            best=more.best if take else self.best,
            best_epoch=more.best_epoch if take else self.best_epoch,
            stop_reason=more.stop_reason,
            history=self.history + more.history[1:],  # `more`'s epoch 0 is this run's last epoch
            n_train_pairs=self.n_train_pairs,
            n_heldout_pairs=self.n_heldout_pairs,
            checkpoints={**self.checkpoints, **more.checkpoints},
            best_score=min(self.best_score, more.best_score),
        )

    def summary(self) -> dict[str, Any]:
        rows = {int(r["epoch"]): r for r in self.history}
        best = rows.get(self.best_epoch, self.history[-1])
        return {
            "best_epoch": self.best_epoch,
            "stop_reason": self.stop_reason,
            "epochs_run": int(self.history[-1]["epoch"]),
            "n_train_pairs": self.n_train_pairs,
            "n_heldout_pairs": self.n_heldout_pairs,
            **{k: v for k, v in best.items() if k != "epoch"},
        }


class PairLogps:
    """Log-probs of the trajectories that pairs use, and their reference values."""

    def __init__(self, trainable: Trainable, adapter: PolicyAdapter, trajs: Sequence[Trajectory],
                 pairs: Pairs, cfg: TuneConfig, rollouts: RolloutSet | None = None) -> None:
        loss = cfg.loss_config()
        # slic's reference term uses every rollout, the other losses only the paired ones
        used = sorted(set(pairs.chosen) | set(pairs.rejected)) if loss.name != "slic" else list(range(len(trajs)))
        self.pos = {t: i for i, t in enumerate(used)}
        self.lp: TrajectoryLogProbs | StreamedLogProbs
        if cfg.stream_logps and rollouts is not None and isinstance(trainable, GoalTrainable):
            self.lp = StreamedLogProbs(adapter, rollouts, [trajs[i].seed for i in used], cfg.logp_batch,
                                       loss.length_normalize, trainable.use_feature_cache,
                                       lengths=[trajs[i].length for i in used])
        else:
            chosen = [trajs[i] for i in used]
            if rollouts is not None and any(not t.obs for t in chosen):  # collected without frames
                chosen = rollouts.load([t.seed for t in chosen])
            self.lp = TrajectoryLogProbs(
                adapter, chosen, cfg.logp_batch, loss.length_normalize, trainable.use_feature_cache
            )
        self.ref = trainable.reference_logps(self.lp)

    def gather(self, v: torch.Tensor, p: Pairs) -> tuple[torch.Tensor, torch.Tensor]:
        return v[[self.pos[i] for i in p.chosen]], v[[self.pos[i] for i in p.rejected]]

    def lengths(self, p: Pairs) -> torch.Tensor:
        return self.lp.lengths[[self.pos[i] for i in p.chosen]]


def epoch_metrics(cfg: TuneConfig, logps: PairLogps, cur: torch.Tensor, train: Pairs,
                  held: Pairs | None) -> dict[str, float]:
    """Held-out loss/accuracy and how far winners and losers moved from the reference."""
    loss_cfg = cfg.loss_config()
    row: dict[str, float] = {}
    if held is not None and len(held):
        hl, hm = preference_loss(loss_cfg, *logps.gather(cur, held), *logps.gather(logps.ref, held),
                                 ref_traj_logps=cur)
        row["heldout/loss"] = float(hl)
        row["heldout/accuracy"] = hm["rewards/accuracies"]
    (tc, tr), (rc, rr) = logps.gather(cur, train), logps.gather(logps.ref, train)
    per_step = 1 if loss_cfg.length_normalize else logps.lengths(train)
    row["logps/chosen_delta_per_step"] = float(((tc - rc) / per_step).mean())
    row["logps/chosen_delta"] = float((tc - rc).mean())
    row["logps/rejected_delta"] = float((tr - rr).mean())
    return row


def split_pairs(pairs: Pairs, cfg: TuneConfig) -> tuple[Pairs, Pairs | None]:
    if cfg.holdout > 0 and len(pairs) >= 2:
        return pairs.split(cfg.holdout, seed=cfg.seed)
    return pairs, None


def checkpoint_epochs(cfg: TuneConfig) -> set[int]:
    """Epoch 0 (the reference) and `cfg.checkpoints` evenly spaced epochs up to the last."""
    k = max(1, cfg.checkpoints)
    return {0, *(round(cfg.epochs * (i + 1) / k) for i in range(k))}


def optimize(
    trainable: Trainable,
    adapter: PolicyAdapter,
    trajectories: Sequence[Trajectory],
    pairs: Pairs,
    cfg: TuneConfig,
    *,
    progress: Any = None,
    label: str = "goal",
    first_epoch: int = 0,
    logps: PairLogps | None = None,
) -> OptimizeResult:
    """Minimise the preference loss over `trainable`, keeping the best snapshot on held-out pairs.

    Epochs are numbered from `first_epoch` (a continuation of an earlier run from its last
    checkpoint) with the first run's `logps`; the loss's reference is always the trainable's."""
    if len(pairs) == 0:
        raise GoalbankError("no preference pairs to tune on", hint="collect more rollouts")
    loss_cfg = cfg.loss_config()
    train, held = split_pairs(pairs, cfg)
    # a continuation passes the first run's: its feature cache and reference log-probs still hold
    logps = logps or PairLogps(trainable, adapter, trajectories, pairs, cfg)
    opt = torch.optim.Adam(trainable.parameters(), lr=cfg.lr)
    history: list[dict[str, float]] = []
    best: tuple[float, int, Any] = (math.inf, first_epoch, trainable.reference())
    checkpoints: dict[int, Any] = {}
    # evenly spaced checkpoints only serve selection by validation rollouts (a copy of every
    # weight each, for a fine-tuning baseline): without it only the best and the last are kept
    spaced = checkpoint_epochs(cfg) if cfg.checkpoint_select == "validation" else {0}
    snapshot_at = {first_epoch + e for e in spaced}
    last_epoch, stop = first_epoch + cfg.epochs, "max_epochs"
    with bar(progress, f"tune {label} ({loss_cfg.name})", cfg.epochs) as advance, deterministic_kernels():
        for epoch in range(first_epoch, last_epoch + 1):
            opt.zero_grad(set_to_none=True)
            cur = trainable.logps(logps.lp)
            slic_ref = cur if loss_cfg.name == "slic" else None
            loss, metrics = preference_loss(loss_cfg, *logps.gather(cur, train), *logps.gather(logps.ref, train),
                                            ref_traj_logps=slic_ref)
            if (extra := trainable.penalty()) is not None:  # EWC / KD / replay terms of a continual baseline
                loss = loss + extra
                metrics = {**metrics, "penalty": float(extra.detach()), "loss": float(loss.detach())}
            with torch.no_grad():
                row = {"epoch": float(epoch), **metrics, **epoch_metrics(cfg, logps, cur.detach(), train, held)}
                row.update(trainable.describe())
            history.append(row)
            if not math.isfinite(row["loss"]):
                stop = "non_finite_loss"
                break
            score = row.get("heldout/loss", row["loss"])
            if score < best[0] - 1e-9:
                best = (score, epoch, trainable.snapshot())
            if epoch in snapshot_at:
                checkpoints[epoch] = trainable.snapshot()
            if epoch == last_epoch:
                break
            if epoch > 0 and row["logps/chosen_delta_per_step"] < -cfg.collapse_nats:
                stop = "collapse"  # even the preferred behaviour became much less likely
                break
            if cfg.patience and epoch - best[1] >= cfg.patience:
                stop = "early_stop"
                break
            loss.backward()
            trainable.check_gradients()
            opt.step()
            trainable.after_step()
            advance(1, note=f"loss {row['loss']:.3f} held-out {score:.3f}")
    checkpoints.setdefault(int(history[-1]["epoch"]), trainable.snapshot())  # where an early stop left it
    checkpoints[best[1]] = best[2]
    return OptimizeResult(best[2], best[1], stop, history, len(train), len(held) if held is not None else 0,
                          checkpoints, best[0])


def optimize_goal(
    adapter: PolicyAdapter,
    trajectories: Sequence[Trajectory],
    pairs: Pairs,
    g_ref: torch.Tensor,
    cfg: TuneConfig,
    *,
    progress: Any = None,
    use_cache: bool = True,
) -> OptimizeResult:
    """PGT's inner loop: the goal alone, from g_ref, with the policy frozen."""
    trainable = GoalTrainable(adapter, g_ref, cfg)
    trainable.use_feature_cache = use_cache
    return optimize(trainable, adapter, trajectories, pairs, cfg, progress=progress)


def tune_offline(
    adapter: PolicyAdapter,
    trajectories: Sequence[Trajectory],
    pairs: Pairs,
    g_ref: torch.Tensor,
    config: TuneConfig | dict[str, Any] | None = None,
    *,
    progress: Any = None,
) -> OptimizeResult:
    """Tune a goal from trajectories recorded elsewhere (e.g. read with RolloutSet.load) and
    pairs from any source (goalbank.pairs, including hand-labelled files)."""
    cfg = config if isinstance(config, TuneConfig) else TuneConfig.resolve(adapter, overrides=config or {})
    n = len(trajectories)
    bad = [i for i in (*pairs.chosen, *pairs.rejected) if not 0 <= i < n]
    if bad:
        raise GoalbankError(f"pairs refer to trajectory index {bad[0]}, but there are {n} trajectories")
    return optimize_goal(adapter, trajectories, pairs, g_ref, cfg, progress=progress)


__all__ = ["STOP_REASONS", "OptimizeResult", "PairLogps", "optimize", "optimize_goal", "split_pairs", "tune_offline"]
