"""Before tuning: does the goal steer this policy at all?

The prompt's goal is compared with contrast goals (zero, negated, a wrong prompt) on the same
paired seeds. If none differs measurably, PGT has nothing to work with (pitfalls note, lesson 1).
"""

from __future__ import annotations

from typing import Any

from goalbank.evaluate import SplitResult, evaluate_goal
from goalbank.stages import TuningContext
from goalbank.stats import paired_diff_ci, paired_test


def goal_effect(ctx: TuningContext, goal: Any, base: SplitResult) -> dict[str, Any]:
    """Paired comparisons of the prompt's goal with each contrast goal on `base`'s first seeds."""
    n = min(ctx.cfg.preflight_episodes, len(base.seeds))
    if n <= 0:
        return {}
    prompt_vals = base.values[:n]
    out: dict[str, Any] = {"episodes": n, "prompt": float(prompt_vals.mean()), "contrasts": {}}
    c = ctx.cfg
    for name, g in ctx.adapter.contrast_goals(goal, ctx.spec.prompt).items():
        r = evaluate_goal(ctx.adapter, ctx.spec, g, "id", n, envs=c.envs, workers=c.workers, pool=c.pool,
                          progress=ctx.progress, label=name)
        out["contrasts"][name] = {
            "score": float(r.values.mean()),
            "diff": paired_diff_ci(prompt_vals, r.values).to_dict(),
            "p": paired_test(prompt_vals, r.values),
        }
    out["goal_matters"] = any(v["p"] < 0.05 for v in out["contrasts"].values())
    return out


def preflight_warning(result: dict[str, Any]) -> str | None:
    """The one message a run prints when the goal showed no measurable effect."""
    if not result or result["goal_matters"]:
        return None
    others = ", ".join(f"{k} {v['score']:.3f}" for k, v in result["contrasts"].items())
    return (
        f"pre-flight: the prompt's goal has no measurable effect (prompt {result['prompt']:.3f} "
        f"vs {others} on {result['episodes']} paired episodes). PGT needs a goal that steers "
        "the policy; expect no gain, and read any change below as noise unless its CI clears zero."
    )


__all__ = ["goal_effect", "preflight_warning"]
