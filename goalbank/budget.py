"""What a tune will cost, said up front: its episode budget, timed at the prompt's own rate.

A poor prompt makes tuning slow because failing episodes run to `max_steps`; the baseline
evaluation that every tune runs first measures exactly that rate, so the estimate costs nothing.
Optimisation time is not included (it depends on the pairs, not on episodes).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from goalbank.config import TuneConfig


@dataclass(frozen=True)
class EpisodeBudget:
    """Episodes one iteration runs at least and at most, and the whole tune's evaluation."""

    iterations: int
    per_iteration_low: int  # N rollouts, the gate's two goals, the stop test
    per_iteration_high: int  # collection up to its bound, every checkpoint of every block
    evaluation: int  # the final goal's held-out episodes, every split
    episodes_per_second: float | None  # the baseline's measured rate (None: not measured)

    def seconds(self) -> tuple[float, float] | None:
        """One iteration's episode time at the prompt's rate, low and high."""
        if not self.episodes_per_second:
            return None
        return self.per_iteration_low / self.episodes_per_second, self.per_iteration_high / self.episodes_per_second

    def line(self) -> str:
        text = (f"budget: at most {self.iterations} iterations of {self.per_iteration_low:,}-"
                f"{self.per_iteration_high:,} episodes each (rollouts, checkpoint validation, stop test), "
                f"then {self.evaluation:,} held-out episodes")
        if (s := self.seconds()) is not None:
            text += (f"; at the prompt's {self.episodes_per_second:.0f} episodes/s an iteration's episodes take "
                     f"{s[0]:.0f}-{s[1]:.0f} s, less as the goal improves and episodes end sooner")
        return text

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def episode_budget(cfg: TuneConfig, splits: int, baseline_episodes: int, baseline_seconds: float) -> EpisodeBudget:
    """The budget `cfg` allows, with the rate measured on the baseline evaluation."""
    validating = cfg.checkpoint_select == "validation" and cfg.val_episodes > 0
    blocks = max(1, cfg.max_epochs // cfg.epochs) if cfg.max_epochs and cfg.epochs else 1
    per_block = (cfg.checkpoints + 1) * cfg.val_episodes if validating else 0  # spaced checkpoints and the best
    stop = cfg.stop_episodes if cfg.stop_rule == "significance" else 0
    gate = 2 * cfg.val_episodes if cfg.val_episodes > 0 else 0
    low = cfg.rollouts + gate + stop
    high = max(cfg.rollouts, cfg.max_iteration_rollouts if cfg.min_winners else cfg.rollouts) + gate + blocks * per_block + stop
    rate = baseline_episodes / baseline_seconds if baseline_seconds >= 0.5 else None
    return EpisodeBudget(cfg.iterations, low, high, cfg.eval_episodes * splits, rate)


__all__ = ["EpisodeBudget", "episode_budget"]
