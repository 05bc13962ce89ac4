"""Issue 13, T1: the rollout session (view memo + table conv1) leaves every episode as it was.

Collects 1,000 id episodes of two tasks from their prompts with and without the session, on the
same seeds, and prints how many episodes differ in outcome or length (float rounding could in
principle flip a sampled action; this counts whether it does).

    python benchmarks/rollout_session_equivalence.py
"""

from __future__ import annotations

from contextlib import nullcontext

from goalbank.adapters.babyai.adapter import BabyAIAdapter

from goalbank.envs import env_factory
from goalbank.pools import make_pool
from goalbank.registry import get_family
from goalbank.rollout import collect
from goalbank.tasks import load_task


def outcomes(adapter: BabyAIAdapter, pool: object, goal: object, spec: object, seeds: list[int]) -> list:
    _, out = collect(adapter, pool, goal, seeds, max_steps=spec.max_steps, scenario="id", goal_ref="bench",
                     salt="eval", record=False)
    return [(o.success, o.length) for o in out]


def main() -> None:
    for task in ("pickup_blue_box", "pickup_yellow_key"):
        spec = load_task(task)
        seeds = spec.split("id").seeds.seeds(1000)  # the held-out id seeds evaluation plays
        adapter = get_family("babyai").build_adapter(spec, {})
        goal = adapter.initial_goal(spec.prompt)
        pool = make_pool(env_factory(spec, "id", adapter), 64)
        with_session = outcomes(adapter, pool, goal, spec, seeds)
        saved = BabyAIAdapter.rollout_session
        BabyAIAdapter.rollout_session = lambda self, g: nullcontext()
        try:
            without = outcomes(adapter, pool, goal, spec, seeds)
        finally:
            BabyAIAdapter.rollout_session = saved
        differ = sum(a != b for a, b in zip(with_session, without, strict=True))
        print(f"{task}: {differ} of {len(seeds)} episodes differ; successes {sum(a[0] for a in with_session)} "
              f"with the session, {sum(b[0] for b in without)} without")


if __name__ == "__main__":
    main()
