"""Running a task's episodes through a `GoalAgent`: every slot busy, each episode audited."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from goalbank.runtime.agent import GoalAgent
from goalbank.runtime.audit import EpisodeRecord


def run_task_episodes(agent: GoalAgent, pool: Any, seeds: Sequence[int], max_steps: int,
                      on_end: Callable[[EpisodeRecord], None] | None = None) -> list[EpisodeRecord]:
    """One episode per seed with the goal each slot serves (alias follow-up between episodes)."""
    queue, live = list(reversed(seeds)), [False] * pool.num_envs
    obs: list[Any] = [None] * pool.num_envs
    rets = [0.0] * pool.num_envs
    done: dict[int, EpisodeRecord] = {}

    def start(i: int) -> None:
        live[i] = bool(queue)
        if live[i]:
            seed = queue.pop()
            obs[i], rets[i] = pool.reset(i, seed), 0.0
            agent.begin_episode(i, seed=seed)

    for i in range(pool.num_envs):
        start(i)
    while any(live):
        first = next(o for o, alive in zip(obs, live, strict=True) if alive)
        actions = agent.act([o if alive else first for o, alive in zip(obs, live, strict=True)])
        res = pool.step([a if alive else None for a, alive in zip(actions, live, strict=True)])
        for i in range(pool.num_envs):
            if not live[i]:
                continue
            obs[i] = res.obs[i]
            rets[i] += float(res.rewards[i])
            ended = bool(res.terminated[i] or res.truncated[i]) or agent.slots[i].steps >= max_steps
            if ended:
                success = bool(res.infos[i].get("success", res.rewards[i] > 0))
                record = agent.end_episode(i, success=success, ret=rets[i], outcome="success" if success else "failure")
                done[record.seed] = record  # type: ignore[index]
                if on_end:
                    on_end(record)
                start(i)
    return [done[s] for s in seeds]
