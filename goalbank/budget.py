"""What a tune will cost, said up front: its episode budget, timed at the prompt's own rate.

A poor prompt makes tuning slow because failing episodes run to `max_steps`; the baseline
evaluation that every tune runs first measures exactly that rate, so the estimate costs nothing.
The bounds follow what `goalbank.stages` runs (validation results are cached per goal, so a goal
scored once is never scored again); optimisation time is not included (it depends on the
pairs, not on episodes).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from goalbank.config import TuneConfig
from goalbank.optimize import checkpoint_epochs


@dataclass(frozen=True)
class EpisodeBudget:
    """Episodes one iteration runs at least and at most, and the held-out evaluations after."""

    iterations: int
    per_iteration_low: int  # N rollouts and the spaced checkpoints of one block; no stop test
    per_iteration_high: int  # collection to its bound, every block's snapshots, both stop-test goals
    evaluation: int  # held-out episodes of the final goal and of every earlier iteration's, all splits
    episodes_per_second: float | None  # the baseline's measured rate (None: not measured here)

    def seconds(self) -> tuple[float, float] | None:
        """One iteration's episode time at the prompt's rate, low and high."""
        if not self.episodes_per_second:
            return None
        return self.per_iteration_low / self.episodes_per_second, self.per_iteration_high / self.episodes_per_second

    def line(self) -> str:
        """The one line `goalbank tune` prints before iteration 1."""
        text = (f"budget: at most {self.iterations} iterations of {self.per_iteration_low:,}-"
                f"{self.per_iteration_high:,} episodes each (rollouts, checkpoint validation, stop test), "
                f"and up to {self.evaluation:,} held-out episodes")
        if (s := self.seconds()) is not None:
            text += (f"; at the prompt's {self.episodes_per_second:.0f} episodes/s an iteration's episodes take "
                     f"{s[0]:.0f}-{s[1]:.0f} s, less as the goal improves and episodes end sooner")
        return text

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def validation_bounds(cfg: TuneConfig, val_episodes: int) -> tuple[int, int]:
    """Validation episodes of one iteration, at least and at most (`val_episodes` as clamped to
    the seeds the split has): with selection by validation, block 1's spaced checkpoints at least;
    at most every block's spaced checkpoints and held-out best, plus the reference in iteration 1.
    Selection by held-out loss validates only the gate: the candidate and, once, the reference."""
    if val_episodes <= 0:
        return 0, 0
    if cfg.checkpoint_select != "validation":
        return 0, 2 * val_episodes
    spaced = len(checkpoint_epochs(cfg) - {0})
    blocks = max(1, cfg.max_epochs // cfg.epochs) if cfg.max_epochs and cfg.epochs else 1
    return spaced * val_episodes, (blocks * (spaced + 1) + 1) * val_episodes


def episode_budget(cfg: TuneConfig, splits: int, val_episodes: int, baseline_episodes: int,
                   baseline_seconds: float | None) -> EpisodeBudget:
    """The budget `cfg` allows; the rate is measured on the baseline evaluation (pass None for
    `baseline_seconds` when the baseline was read back from a run folder rather than run)."""
    val_low, val_high = validation_bounds(cfg, val_episodes)
    stop = 2 * cfg.stop_episodes if cfg.stop_rule == "significance" else 0  # reference and candidate
    most = cfg.max_iteration_rollouts if cfg.min_winners else cfg.rollouts
    low, high = cfg.rollouts + val_low, most + val_high + stop
    evaluation = splits * (cfg.eval_episodes + max(0, cfg.iterations - 1) * cfg.intermediate_eval_episodes)
    rate = baseline_episodes / baseline_seconds if baseline_seconds and baseline_seconds >= 0.5 else None
    return EpisodeBudget(cfg.iterations, low, high, evaluation, rate)


__all__ = ["EpisodeBudget", "episode_budget", "validation_bounds"]
