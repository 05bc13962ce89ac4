"""`goalbank run`: episodes with the deployed goal, or a mission through a planner (goalbank.runtime)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from goalbank.cli.common import BankOption, JsonOption, console, err_console, open_bank, print_json
from goalbank.cli.eval_commands import TrustedOption
from rich.table import Table

MISSION_SEED0 = 7_000_000  # mission layouts: disjoint from every shipped task's seeds


def read_plan_file(path: Path) -> tuple[str, list[dict[str, Any]]]:
    """A plan file: `mission = "..."` (optional) and `[[subtask]]` tables with `task` (and `timeout`)."""
    import tomllib

    from goalbank.errors import GoalbankError

    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise GoalbankError(f"cannot read plan {path}: {e}", hint="a plan is TOML with [[subtask]] task = \"...\"") from e
    subs = data.get("subtask")
    if not isinstance(subs, list) or not subs or not all(isinstance(s, dict) and isinstance(s.get("task"), str)
                                                         for s in subs):
        raise GoalbankError(f"{path}: no [[subtask]] tables with a task name",
                            hint='write e.g.\n[[subtask]]\ntask = "goto_grey_key"\n[[subtask]]\ntask = "pickup_blue_box"')
    return str(data.get("mission", "")), subs


def plan_from_file(path: Path, catalog: Any) -> Any:
    from goalbank.runtime import Plan, SubTask

    mission, subs = read_plan_file(path)
    plan = Plan(mission=mission or " then ".join(s["task"] for s in subs), planner=f"file {path.name}")
    from goalbank.errors import GoalbankError

    for s in subs:
        entry = catalog.by_name(s["task"])
        if entry is None:
            plan.missing.append(f"{s['task']!r} (no such task in the bank)")
            continue
        timeout = s.get("timeout", entry.max_steps)
        if not isinstance(timeout, int) or isinstance(timeout, bool) or timeout < 1:
            raise GoalbankError(f"{path}: subtask {s['task']!r}: timeout must be a positive whole number of steps, "
                                f"not {timeout!r}", hint="e.g. timeout = 64, or leave it out (the task's max_steps)")
        plan.subtasks.append(SubTask(entry.task, entry.check(), entry.phrases[0] if entry.phrases else entry.task,
                                     timeout))
    return plan


def check_mission(plan: Any) -> None:
    """What the mission environment can verify, checked before anything runs."""
    from goalbank.errors import GoalbankError

    incomplete = [s.task for s in plan.subtasks if set(s.check) != {"instr", "color", "obj_type"}]
    if incomplete:
        raise GoalbankError(f"the specs of {', '.join(incomplete)} do not say instr, color and obj_type in [env]",
                            hint="a mission's sub-tasks must name what the environment checks")
    kinds = [(s.check["instr"], s.check["color"], s.check["obj_type"]) for s in plan.subtasks]
    if not 1 <= len(kinds) <= 4:
        raise GoalbankError(f"a mission has 1 to 4 sub-tasks, this plan has {len(kinds)}", hint="split the mission")
    if any(k[0] == "pickup" for k in kinds[:-1]):
        raise GoalbankError("only a mission's last sub-task may be a pickup: the agent carries one object and cannot "
                            "drop it", hint="put the pickup last, e.g. 'go to the grey key, then pick up the blue box'")
    if len({k[1:] for k in kinds}) != len(kinds):
        raise GoalbankError("a mission's sub-tasks must name different objects", hint="name each object once")


class FixedPlanner:
    """The plan already made (from --plan, or --mission planned once): the same for every episode."""

    name = "fixed"

    def __init__(self, plan: Any) -> None:
        self.fixed = plan

    def plan(self, mission: str, catalog: Any) -> Any:
        return self.fixed


def on_pool(factory: Any, envs: int, n: int, description: str, run: Callable[[Any, Callable[..., None]], Any]) -> Any:
    """`run(pool, advance)` on a serial pool of up to `envs` slots, under a progress bar of `n`."""
    from goalbank.pools import SerialEnvPool
    from goalbank.progress import bar, make_progress

    with make_progress(err_console) as progress, bar(progress, description, n) as advance:
        pool = SerialEnvPool(factory, min(envs, n))
        try:
            return run(pool, advance)
        finally:
            pool.close()


def record_videos(factory: Any, folder: Path, name: str, run: Callable[[Any], Any]) -> list[str]:
    """`run(recorder)` on a one-slot recording pool; its episodes saved as GIFs in `folder`."""
    from goalbank.runtime.video import RecordingPool

    recorder = RecordingPool(factory, 1)
    try:
        run(recorder)
        return [str(p) for p in recorder.save(folder, name)]
    finally:
        recorder.close()


def probe_video(factory: Any, seed: int) -> None:
    """Fail before any episode runs if the environment cannot be filmed."""
    from goalbank.runtime.video import RecordingPool

    probe = RecordingPool(factory, 1)
    try:
        probe.reset(0, seed)
    finally:
        probe.close()


def mission_table(outcomes: list[Any]) -> Table:
    table = Table(title="goalbank run: missions (minigrid's check)")
    table.add_column("seed", no_wrap=True)
    table.add_column("outcome", no_wrap=True)
    table.add_column("sub-tasks", overflow="fold")
    for o in outcomes[:20]:
        table.add_row(str(o.seed), o.outcome, ", ".join(f"{s.task} {s.status} ({s.steps})" for s in o.subtasks))
    return table


def summary_line(values: list[float], what: str) -> str:
    from goalbank.stats import mean_ci

    e = mean_ci(values)
    return f"{what}: {e.mean:.3f} [{e.lo:.3f}, {e.hi:.3f}] over {len(values)} episodes (95% CI)"


def run(
    task: Annotated[str | None, typer.Argument(help="Task to run with its deployed goal (@prod, else latest).")] = None,
    mission: Annotated[str | None, typer.Option(help="A mission in words, planned into bank tasks.")] = None,
    plan: Annotated[Path | None, typer.Option(help="A plan file: [[subtask]] task = \"...\" tables.")] = None,
    episodes: Annotated[int, typer.Option(help="Episodes to run.")] = 20,
    split: Annotated[str, typer.Option(help="The task's split whose seeds to use (episode i: seed i).")] = "id",
    follow: Annotated[str, typer.Option(help="Alias to serve and follow between episodes.")] = "prod",
    planner: Annotated[str, typer.Option(help="rules (no model) or llm (with --llm-command).")] = "rules",
    llm_command: Annotated[str | None, typer.Option(help="The llm planner's model: a command reading the "
                                                          "prompt on stdin, printing a JSON list of tasks.")] = None,
    envs: Annotated[int, typer.Option(help="Parallel environments.")] = 16,
    audit: Annotated[Path | None, typer.Option(help="Append one JSON line per episode and event here.")] = None,
    video: Annotated[Path | None, typer.Option(help="Save the first few episodes as GIFs in this folder.")] = None,
    video_episodes: Annotated[int, typer.Option(help="How many episodes --video saves.")] = 3,
    adapter_option: Annotated[
        list[str] | None, typer.Option("--adapter-option", "-O", help="key=value for the adapter.")
    ] = None,
    trusted: TrustedOption = None,
    bank: BankOption = None,
    json_out: JsonOption = False,
) -> None:
    """Run TASK's deployed goal for some episodes, or a --mission / --plan through a planner,
    with the deployment runtime: per-episode versions, alias follow-up, an audit trail."""
    from goalbank.errors import GoalbankError

    if sum(x is not None for x in (task, mission, plan)) != 1:
        raise GoalbankError("give one of: TASK, --mission TEXT or --plan FILE",
                            hint='e.g. goalbank run pickup_blue_box, or goalbank run --mission "go to the grey key, '
                                 'then pick up the blue box"')
    if episodes < 1 or envs < 1 or video_episodes < 1:
        raise GoalbankError("--episodes, --envs and --video-episodes must be at least 1", hint="e.g. --episodes 20")
    gb = open_bank(bank)
    if task is not None:
        return run_task(gb, task, episodes, split, follow, envs, audit, video, video_episodes, adapter_option,
                        trusted, json_out)
    return run_mission(gb, mission, plan, episodes, follow, planner, llm_command, envs, audit, video,
                       video_episodes, adapter_option, trusted, json_out)


def build_agent(gb: Any, ref: str, num_envs: int, follow: str, audit: Path | None, adapter_option: list[str] | None,
                trusted: list[Path] | None, salt: str) -> tuple[Any, Any, Any]:
    """(agent, policy, spec) for the goal `ref`: the policy rebuilt from what the goal recorded."""
    from goalbank.cli.tune_commands import parse_options

    from goalbank.episode import policy_of
    from goalbank.evaluate import recorded_spec
    from goalbank.registry import get_family
    from goalbank.runtime import GoalAgent

    record = gb.get(ref)
    spec = recorded_spec(record.meta)
    get_family(spec.family).check_ready(spec)
    policy = policy_of(record, parse_options(adapter_option), False)
    agent = GoalAgent(policy, gb, num_envs=num_envs, follow=follow, trusted_keys=trusted, audit_path=audit,
                      salt=salt, log=lambda m: err_console.print(f"[yellow]{m}[/]", highlight=False))
    return agent, policy, spec


def run_task(gb: Any, task: str, episodes: int, split: str, follow: str, envs: int, audit: Path | None,
             video: Path | None, video_episodes: int, adapter_option: list[str] | None, trusted: list[Path] | None,
             json_out: bool) -> None:
    from goalbank.envs import env_factory
    from goalbank.errors import GoalbankError
    from goalbank.evaluate import EVAL_SALT, default_ref
    from goalbank.runtime.episodes import run_task_episodes

    ref = default_ref(gb, task, follow)
    agent, policy, spec = build_agent(gb, ref, min(envs, episodes), follow, audit, adapter_option, trusted, EVAL_SALT)
    if split not in ("train", *spec.eval):
        raise GoalbankError(f"task {spec.name!r} has no split {split!r}",
                            hint=f"choose one of: {', '.join(['train', *spec.eval])}")
    agent.set_task(ref.split("@")[0])
    seeds = spec.split(split).seeds.seeds(episodes)
    factory = env_factory(spec, split, policy)
    if video is not None:
        probe_video(factory, seeds[0])
    records = on_pool(factory, envs, len(seeds), f"run {spec.name}", lambda pool, advance: run_task_episodes(
        agent, pool, seeds, spec.max_steps, on_end=lambda r: advance()))
    gifs = []
    if video is not None:
        video_agent, _, _ = build_agent(gb, ref, 1, follow, None, adapter_option, trusted, EVAL_SALT)
        video_agent.set_task(ref.split("@")[0])
        gifs = record_videos(factory, video, spec.name, lambda recorder: run_task_episodes(
            video_agent, recorder, seeds[:video_episodes], spec.max_steps))
    values = [float(bool(r.success)) for r in records]
    versions = sorted({v for r in records for v in r.versions})
    if json_out:
        return print_json({"task": spec.name, "split": split, "served": versions, "videos": gifs,
                           "success": values and sum(values) / len(values),
                           "episodes": [r.to_dict() for r in records],
                           "events": agent.audit.events})
    console.print(summary_line(values, f"{spec.name} ({split}) success with {', '.join(versions)}"))
    for path in gifs:
        console.print(f"video: {path}")
    return None


def run_mission(gb: Any, mission: str | None, plan_path: Path | None, episodes: int, follow: str, planner_name: str,
                llm_command: str | None, envs: int, audit: Path | None, video: Path | None, video_episodes: int,
                adapter_option: list[str] | None, trusted: list[Path] | None, json_out: bool) -> None:
    from goalbank.errors import GoalbankError, PlanNotRunnableError
    from goalbank.registry import get_family
    from goalbank.runtime import TaskCatalog, get_planner, run_missions
    from goalbank.runtime.planners.llm import command_completion

    catalog = TaskCatalog.from_bank(gb, follow)
    if plan_path is not None:
        plan = plan_from_file(plan_path, catalog)
    else:
        options = {"complete": command_completion(llm_command)} if planner_name == "llm" and llm_command else {}
        plan = get_planner(planner_name, **options).plan(mission or "", catalog)
    if not plan.runnable:
        if json_out:
            print_json({"plan": plan.to_dict(), "outcome": "missing"})
            raise typer.Exit(1)
        raise PlanNotRunnableError(
            f"the plan cannot run: {'; '.join(plan.missing) or 'it has no sub-tasks'}",
            hint=f"the bank's tasks are: {', '.join(catalog.names()) or 'none'}; tune the missing ones, or rephrase")
    check_mission(plan)
    first = catalog.by_name(plan.subtasks[0].task)
    families = {catalog.by_name(s.task).family for s in plan.subtasks}  # type: ignore[union-attr]
    if len(families) != 1:
        raise GoalbankError(f"a mission runs one policy, and its tasks use {sorted(families)}",
                            hint="plan with tasks of one family")
    family = get_family(first.family)  # type: ignore[union-attr]
    if family.missions is None:
        raise GoalbankError(f"the {family.name} family has no mission environment",
                            hint="missions run on the embedded default (babyai); see docs/deployment.md")
    ref = f"{plan.subtasks[0].task}@{follow}" if follow in gb.aliases(plan.subtasks[0].task) else plan.subtasks[0].task
    agent, _, spec = build_agent(gb, ref, min(envs, episodes), follow, audit, adapter_option, trusted, "run")
    for sub in plan.subtasks:  # every goal checked (integrity, policy, signature) before the first step
        agent.resolve(agent.request_for(sub.task))
    room = spec.split("id").options
    factory = family.load("missions")(
        subtasks=[{**s.check, "phrase": s.phrase} for s in plan.subtasks],
        room_size=room.get("room_size", 8), num_dists=max(0, room.get("num_dists", 8) - len(plan.subtasks)),
        max_steps=sum(s.timeout for s in plan.subtasks))
    seeds = list(range(MISSION_SEED0, MISSION_SEED0 + episodes))
    if video is not None:
        probe_video(factory, seeds[0])
    fixed = FixedPlanner(plan)
    outcomes = on_pool(factory, envs, len(seeds), "missions", lambda pool, advance: run_missions(
        agent, pool, seeds, fixed, catalog, on_end=lambda o: advance()))
    gifs = []
    if video is not None:
        video_agent, _, _ = build_agent(gb, ref, 1, follow, None, adapter_option, trusted, "run")
        video_agent.set_task(plan.subtasks[0].task)
        gifs = record_videos(factory, video, "mission", lambda recorder: run_missions(
            video_agent, recorder, seeds[:video_episodes], fixed, catalog))
    if json_out:
        return print_json({"plan": plan.to_dict(), "videos": gifs, "outcomes": [o.to_dict() for o in outcomes],
                           "success": sum(o.success for o in outcomes) / len(outcomes), "events": agent.audit.events})
    console.print(f"plan ({plan.planner}): " + " -> ".join(s.task for s in plan.subtasks))
    console.print(mission_table(outcomes))
    console.print(summary_line([float(o.success) for o in outcomes], "mission success"))
    for path in gifs:
        console.print(f"video: {path}")
    return None


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command()(run)
