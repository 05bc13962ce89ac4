"""Running missions: a planner's sub-tasks, each with its bank goal, chained in one episode.

The environment (a family's `missions` factory) reports, each step, whether the step
completed each sub-task (`info["subtask_status"]`, keyed by the sub-task's check values, e.g.
"goto grey key") and the whole mission's verdict (`info["success"]`). The runner advances a
slot to its next sub-task when the current one reports success, switching that slot's goal
(a cached goal: no disk read), and ends the episode on the mission's end, a sub-task's failure
or a sub-task that runs past its timeout. A plan naming a task the bank lacks is an outcome,
`missing`, before any step is taken.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from goalbank.runtime.agent import GoalAgent
from goalbank.runtime.planners.base import Plan, Planner, SubTask, TaskCatalog


@dataclass
class SubTaskOutcome:
    task: str
    status: str = "not reached"  # done | timeout | failed | ended (the episode ended) | not reached
    steps: int = 0
    served: str | None = None  # the exact version that served it


@dataclass
class MissionOutcome:
    seed: int
    mission: str
    outcome: str  # success | timeout | failed | ended | missing
    success: bool  # the environment's (minigrid's) verdict on the whole mission
    in_order: bool  # every sub-task completed in the plan's order
    steps: int
    subtasks: list[SubTaskOutcome] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        if self.outcome == "missing":
            return "not run: " + "; ".join(self.missing)
        parts = [f"{s.task} {s.status} ({s.steps} steps)" for s in self.subtasks]
        return f"{self.outcome}: " + ", ".join(parts)


def check_key(sub: SubTask) -> str:
    return " ".join(str(v) for v in sub.check.values())


@dataclass
class MissionSlot:
    seed: int
    plan: Plan
    outcomes: list[SubTaskOutcome]
    index: int = 0
    steps: int = 0


class MissionRunner:
    """Keeps every slot of `pool` on a mission, planned from the mission text the env shows."""

    def __init__(self, agent: GoalAgent, pool: Any, planner: Planner, catalog: TaskCatalog,
                 on_end: Callable[[MissionOutcome], None] | None = None) -> None:
        self.agent, self.pool, self.planner, self.catalog = agent, pool, planner, catalog
        self.on_end = on_end or (lambda outcome: None)
        self.slots: list[MissionSlot | None] = [None] * pool.num_envs
        self.obs: list[Any] = [None] * pool.num_envs
        self.results: dict[int, MissionOutcome] = {}

    def start(self, i: int, queue: list[int]) -> None:
        """Give slot `i` the next seed whose plan can run (others end at once as `missing`)."""
        while queue:
            seed = queue.pop()
            obs = self.pool.reset(i, seed)
            plan = self.planner.plan(str(obs["mission"]), self.catalog)
            if not plan.runnable:
                self.finish(MissionOutcome(seed, plan.mission, "missing", False, False, 0,
                                           missing=plan.missing or ["the plan is empty"]))
                continue
            self.agent.set_task(plan.subtasks[0].task, slots=[i])
            self.agent.begin_episode(i, seed=seed, later_tasks=[s.task for s in plan.subtasks[1:]])
            self.slots[i] = MissionSlot(seed, plan, [SubTaskOutcome(s.task) for s in plan.subtasks])
            self.slots[i].outcomes[0].served = self.agent.slots[i].served.ref  # type: ignore[union-attr]
            self.obs[i] = obs
            return
        self.slots[i] = None

    def finish(self, outcome: MissionOutcome) -> None:
        self.results[outcome.seed] = outcome
        self.on_end(outcome)

    def end(self, i: int, outcome: str, success: bool) -> None:
        s = self.slots[i]
        assert s is not None
        in_order = all(o.status == "done" for o in s.outcomes)
        if s.index < len(s.outcomes) and s.outcomes[s.index].status == "not reached":
            s.outcomes[s.index].status = outcome if outcome in ("timeout", "failed") else "ended"
        result = MissionOutcome(s.seed, s.plan.mission, outcome, success, in_order, s.steps, s.outcomes)
        self.agent.end_episode(i, success=success, outcome=outcome, mission=s.plan.mission,
                               subtasks=[asdict(o) for o in s.outcomes])
        self.finish(result)

    def advance(self, i: int, info: dict[str, Any], done: bool) -> bool:
        """Account one step of slot `i`; True when its episode is over."""
        s = self.slots[i]
        assert s is not None
        s.steps += 1
        current = s.outcomes[s.index]
        current.steps += 1
        sub = s.plan.subtasks[s.index]
        status = info.get("subtask_status", {}).get(check_key(sub), "continue")
        success = bool(info.get("success", False))
        if status == "success":
            current.status = "done"
            s.index += 1
            if s.index == len(s.outcomes):
                self.end(i, "success" if success else "ended", success)
                return True
            served = self.agent.set_task(s.plan.subtasks[s.index].task, slots=[i])
            s.outcomes[s.index].served = served.ref
        elif status == "failure":
            current.status = "failed"
            self.end(i, "failed", False)
            return True
        elif current.steps >= sub.timeout:
            current.status = "timeout"
            self.end(i, "timeout", False)
            return True
        if done:
            self.end(i, "success" if success else "ended", success)
            return True
        return False

    def run(self, seeds: Sequence[int]) -> list[MissionOutcome]:
        queue = list(reversed(seeds))
        for i in range(self.pool.num_envs):
            self.start(i, queue)
        while any(s is not None for s in self.slots):
            live = next(o for o, s in zip(self.obs, self.slots, strict=True) if s is not None)
            obs = [o if s is not None else live for o, s in zip(self.obs, self.slots, strict=True)]
            actions = self.agent.act(obs)
            res = self.pool.step([a if s is not None else None for a, s in zip(actions, self.slots, strict=True)])
            for i, s in enumerate(self.slots):
                if s is None:
                    continue
                self.obs[i] = res.obs[i]
                if self.advance(i, res.infos[i], bool(res.terminated[i] or res.truncated[i])):
                    self.start(i, queue)
        return [self.results[s] for s in seeds]


def run_missions(agent: GoalAgent, pool: Any, seeds: Sequence[int], planner: Planner, catalog: TaskCatalog,
                 on_end: Callable[[MissionOutcome], None] | None = None) -> list[MissionOutcome]:
    """One mission per seed (the env draws or fixes it), run through `agent` on `pool`."""
    return MissionRunner(agent, pool, planner, catalog, on_end).run(seeds)
