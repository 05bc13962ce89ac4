"""Before tuning: does the goal steer this policy at all, and is there room to gain?

The prompt's goal and contrast goals (zero, negated, a wrong prompt) run on the same paired
seeds. Goals steer the policy when *any two* of them can be told apart (pitfalls note, lesson
1): a poor prompt that scores like the zero goal is still a prompt PGT can fix, as long as
some goal makes the policy behave differently. Three verdicts, each with its own message:

* `no_effect`: no two goals differ measurably although some score well above zero; PGT has
  nothing to work with;
* `at_floor`: no two goals differ, but every one scores near zero, so the check has no power
  (a poor prompt beside contrast goals that also fail looks exactly like this);
* `room_to_gain`: goals steer the policy and the prompt scores well below the best possible;
* `steers`: goals steer the policy and the prompt is already good (nothing to warn about).
"""

from __future__ import annotations

from itertools import combinations
from typing import Any

from goalbank.evaluate import SplitResult, evaluate_goal
from goalbank.stages import TuningContext
from goalbank.stats import paired_diff_ci, paired_test

#: below this share of the metric's best (success 1.0), a prompt is said to have room to gain
ROOM_TO_GAIN_BELOW = 0.5
#: when every goal's success is below this, "cannot be told apart" says nothing about steering
FLOOR_BELOW = 0.1


def goal_effect(ctx: TuningContext, goal: Any, base: SplitResult) -> dict[str, Any]:
    """Paired comparisons of the prompt's goal and each contrast goal on `base`'s first seeds."""
    n = min(ctx.cfg.preflight_episodes, len(base.seeds))
    if n <= 0:
        return {}
    values = {"prompt": base.values[:n]}
    c = ctx.cfg
    for name, g in ctx.adapter.contrast_goals(goal, ctx.spec.prompt).items():
        values[name] = evaluate_goal(ctx.adapter, ctx.spec, g, "id", n, envs=c.envs, workers=c.workers,
                                     pool=c.pool, progress=ctx.progress, label=name, pools=ctx.pools).values
    out: dict[str, Any] = {"episodes": n, "prompt": float(values["prompt"].mean()), "contrasts": {}}
    for name, v in values.items():
        if name != "prompt":
            out["contrasts"][name] = {"score": float(v.mean()), "diff": paired_diff_ci(values["prompt"], v).to_dict(),
                                      "p": paired_test(values["prompt"], v)}
    pairs = {f"{a} vs {b}": paired_test(values[a], values[b]) for a, b in combinations(values, 2)}
    out["pairwise_p"] = pairs
    out["goal_matters"] = any(p < 0.05 for p in pairs.values())
    out["verdict"] = verdict(out, ctx.spec.metric)
    return out


def verdict(result: dict[str, Any], metric: str) -> str:
    if not result["goal_matters"]:
        scores = [result["prompt"], *(c["score"] for c in result["contrasts"].values())]
        return "at_floor" if metric == "success" and max(scores) < FLOOR_BELOW else "no_effect"
    if metric == "success" and result["prompt"] < ROOM_TO_GAIN_BELOW:
        return "room_to_gain"
    return "steers"


def preflight_message(result: dict[str, Any]) -> str | None:
    """The one message a run prints about its pre-flight (None when there is nothing to say)."""
    if not result:
        return None
    others = ", ".join(f"{k} {v['score']:.3f}" for k, v in result["contrasts"].items())
    scores = f"prompt {result['prompt']:.3f} vs {others} on {result['episodes']} paired episodes"
    if result["verdict"] == "no_effect":
        return (
            f"pre-flight: no two of these goals can be told apart ({scores}). PGT needs a goal that steers "
            "the policy; expect no gain, and read any change below as noise unless its CI clears zero."
        )
    if result["verdict"] == "at_floor":
        return (
            f"pre-flight: every goal tried scores near zero ({scores}), so this check cannot tell "
            "whether goals steer the policy. A poor prompt looks like this too: PGT collects until it "
            "has enough successes, and its stop test ends the run if an iteration gains nothing. "
            "Failing episodes run to max_steps, so the first iterations are the slowest."
        )
    if result["verdict"] == "room_to_gain":
        return (
            f"pre-flight: goals steer this policy, and the prompt has room to gain ({scores}). "
            "A poor prompt is what PGT is for; its first iterations are the slowest, because most "
            "rollouts fail and failures run to max_steps."
        )
    return None


__all__ = ["FLOOR_BELOW", "ROOM_TO_GAIN_BELOW", "goal_effect", "preflight_message", "verdict"]
