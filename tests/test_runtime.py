"""The deployment runtime (issue 17): GoalAgent, alias follow-up, the audit trail, planners,
missions on real minigrid BabyAI levels, and `goalbank run`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from goalbank.adapters.toy.adapter import ToyAdapter

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.config import TuneConfig
from goalbank.envs import env_factory
from goalbank.errors import GoalbankError, UntrustedGoalError
from goalbank.pools import SerialEnvPool
from goalbank.runtime import GoalAgent, LLMPlanner, RulePlanner, TaskCatalog, run_missions
from goalbank.runtime.episodes import run_task_episodes
from goalbank.runtime.planners.rules import clauses, read_clause
from goalbank.tasks import load_task

from .conftest import run_cli

TOY = {"iterations": 1, "stop_rule": "fixed", "start_from": "prompt", "rollouts": 120, "pairs": 30, "epochs": 10,
       "eval_episodes": 50, "val_episodes": 50, "preflight_episodes": 0, "envs": 16}
BABYAI = {"iterations": 1, "stop_rule": "fixed", "start_from": "prompt", "rollouts": 64, "min_winners": 0, "epochs": 3,
          "max_epochs": 0, "eval_episodes": 20, "preflight_episodes": 0, "val_episodes": 20, "envs": 16}


def put_toy(bank: GoalBank, goal: torch.Tensor, adapter: ToyAdapter, spec) -> int:
    """A version of toy_right as a tune stores it (the spec recorded with it)."""
    rec = bank.put("toy_right", goal, prompt=spec.prompt, adapter="toy", policy_fingerprint=adapter.fingerprint,
                   method="hand", config={"task_spec": spec.to_dict()})
    return rec.version


@pytest.fixture
def toy_bank(tmp_path: Path):
    adapter, spec = ToyAdapter(), load_task("toy_right")
    bank = GoalBank(tmp_path / "bank")
    v1 = put_toy(bank, adapter.initial_goal({"kind": "text", "text": "right"}), adapter, spec)
    bank.tag(f"toy_right:v{v1}", "prod")
    return bank, adapter, spec


def toy_pool(spec, adapter, n: int = 4) -> SerialEnvPool:
    return SerialEnvPool(env_factory(spec, "id", adapter), n)


def test_set_task_checks_once_and_a_cached_switch_reads_nothing(toy_bank, monkeypatch) -> None:
    bank, adapter, spec = toy_bank
    agent = GoalAgent(adapter, bank, num_envs=2, follow="prod")
    served = agent.set_task("toy_right")
    assert served.ref == "toy_right:v1"
    import goalbank.deploy

    def no_reads(*a, **k):
        raise AssertionError("a cached goal was read again")

    monkeypatch.setattr(goalbank.deploy, "load", no_reads)
    monkeypatch.setattr(type(bank), "resolve", no_reads)
    assert agent.set_task("toy_right", slots=[1]) is served  # mid-episode switch: no disk read
    obs = [toy_pool(spec, adapter, 2).reset(i, i) for i in range(2)]
    assert len(agent.act(obs)) == 2


def test_a_moved_alias_is_picked_up_between_episodes_only_and_audited(toy_bank, tmp_path: Path) -> None:
    bank, adapter, spec = toy_bank
    audit = tmp_path / "audit.jsonl"
    agent = GoalAgent(adapter, bank, num_envs=1, follow="prod", audit_path=audit)
    agent.set_task("toy_right")
    pool = toy_pool(spec, adapter, 1)
    obs = pool.reset(0, 1)
    agent.begin_episode(0, seed=1)
    agent.act([obs])
    v2 = put_toy(bank, adapter.initial_goal({"kind": "text", "text": "left"}), adapter, spec)
    bank.tag(f"toy_right:v{v2}", "prod")  # moved mid-episode
    assert agent.slots[0].served.ref == "toy_right:v1"  # this episode keeps its goal
    agent.act([obs])
    first = agent.end_episode(0, success=True)
    agent.begin_episode(0, seed=2)
    assert agent.slots[0].served.ref == f"toy_right:v{v2}"
    second = agent.end_episode(0, success=False)
    assert first.versions == ["toy_right:v1"] and second.versions == [f"toy_right:v{v2}"]
    rows = [json.loads(line) for line in audit.read_text().splitlines()]
    assert [r["kind"] for r in rows] == ["episode", "alias_moved", "episode"]
    assert rows[1]["old"] == "toy_right:v1" and rows[1]["new"] == f"toy_right:v{v2}"
    assert [e.episode for e in agent.audit.served_by("toy_right:v1")] == [first.episode]


def test_a_corrupted_goal_leaves_the_agent_on_the_last_good_version(toy_bank) -> None:
    bank, adapter, spec = toy_bank
    messages: list[str] = []
    agent = GoalAgent(adapter, bank, follow="prod", log=messages.append)
    agent.set_task("toy_right")
    v2 = put_toy(bank, adapter.initial_goal({"kind": "text", "text": "left"}), adapter, spec)
    path = bank.root / "tasks" / "toy_right" / f"v{v2}.safetensors"
    data = bytearray(path.read_bytes())
    data[-5] ^= 0xFF  # one flipped byte in the tensor data
    path.chmod(0o644)
    path.write_bytes(bytes(data))
    bank.tag(f"toy_right:v{v2}", "prod")
    agent.begin_episode(0, seed=3)  # does not raise
    assert agent.slots[0].served.ref == "toy_right:v1"
    assert agent.audit.events[-1]["kind"] == "alias_check_failed" and "toy_right:v1" in messages[-1]
    obs = toy_pool(spec, adapter, 1).reset(0, 3)
    assert len(agent.act([obs])) == 1  # still acting, on v1
    with pytest.raises(GoalbankError):  # asked for explicitly, the bad version is refused
        agent.set_task(f"toy_right:v{v2}")
    assert agent.slots[0].served.ref == "toy_right:v1"


def test_an_unreachable_bank_leaves_the_agent_on_its_goal(toy_bank, monkeypatch) -> None:
    bank, adapter, _ = toy_bank
    agent = GoalAgent(adapter, bank, follow="prod")
    agent.set_task("toy_right")

    def unreachable(*a, **k):
        raise OSError("network share gone")

    monkeypatch.setattr(type(bank), "aliases", unreachable)
    agent.begin_episode(0)
    assert agent.slots[0].served.ref == "toy_right:v1"
    assert "network share gone" in agent.audit.events[-1]["error"]


def test_signed_goals_only_with_trusted_keys(toy_bank, tmp_path: Path) -> None:
    bank, adapter, _ = toy_bank
    from goalbank.bank.signing import generate_key, sign_version

    key = tmp_path / "release"
    generate_key(key)
    pub = tmp_path / "release.pub"
    with pytest.raises(UntrustedGoalError):
        GoalAgent(adapter, bank, trusted_keys=[pub]).set_task("toy_right@prod")
    sign_version(bank, "toy_right:v1", key)
    assert GoalAgent(adapter, bank, trusted_keys=[pub]).set_task("toy_right@prod").ref == "toy_right:v1"


def test_task_episodes_match_the_adapter_called_directly(toy_bank) -> None:
    """The runtime adds bookkeeping, never behaviour: same seeds, same actions, same outcomes."""
    bank, adapter, spec = toy_bank
    from goalbank.rollout import collect

    seeds = list(range(1_000_000, 1_000_040))
    agent = GoalAgent(adapter, bank, num_envs=8, follow="prod", salt="eval")
    agent.set_task("toy_right")
    records = run_task_episodes(agent, toy_pool(spec, adapter, 8), seeds, spec.max_steps)
    goal = bank.get("toy_right@prod").goal
    _, outcomes = collect(adapter, toy_pool(spec, adapter, 8), goal, seeds, max_steps=spec.max_steps,
                          scenario="id", goal_ref="x", salt="eval", record=False)
    assert [(r.success, r.steps) for r in records] == [(o.success, o.length) for o in outcomes]


# ------------------------------------------------------------------------------- planners
def test_the_rule_planner_reads_user_phrasing_in_order() -> None:
    assert clauses("walk over to the gray key, then collect the blue cube") == [
        "walk over to the grey key", "collect the blue cube"]
    assert clauses("go to the red box after you go to the grey key") == ["go to the grey key", "go to the red box"]
    assert read_clause("grab the crimson crate") == {"instr": "pickup", "color": "red", "obj_type": "box"}
    assert read_clause("approach the emerald chest") == {"instr": "goto", "color": "green", "obj_type": "box"}
    assert read_clause("dance with the unicorn") is None


@pytest.fixture(scope="module")
def babyai_bank(tmp_path_factory):
    """Two BabyAI tasks tuned at a tiny budget, tagged prod: what a deployment serves."""
    pytest.importorskip("minigrid")
    import goalbank.adapters

    bank = GoalBank(tmp_path_factory.mktemp("babyai") / "bank")
    adapter = goalbank.adapters.load("babyai")
    for task in ("goto_grey_key", "pickup_blue_box"):
        spec = load_task(task)
        report = tune(spec, adapter, bank, TuneConfig.resolve(adapter, spec.tuning, BABYAI), log=lambda m: None)
        version = next((r["version"] for r in reversed(report.iterations) if r.get("version")), report.prompt_version)
        bank.tag(f"{task}:v{version}", "prod")
    return bank, adapter


def test_missions_run_on_minigrid_and_report_every_sub_task(babyai_bank) -> None:
    from goalbank.adapters.babyai.missions import mission_env_factory

    bank, adapter = babyai_bank
    catalog = TaskCatalog.from_bank(bank, "prod")
    plan = RulePlanner().plan("walk over to the gray key, then collect the blue cube", catalog)
    assert [s.task for s in plan.subtasks] == ["goto_grey_key", "pickup_blue_box"] and plan.runnable
    agent = GoalAgent(adapter, bank, num_envs=8, follow="prod")
    agent.set_task("goto_grey_key")
    pool = SerialEnvPool(mission_env_factory(subtasks=[{**s.check, "phrase": s.phrase} for s in plan.subtasks]), 8)
    out = run_missions(agent, pool, list(range(24)), RulePlanner(), catalog)
    assert len(out) == 24 and all(o.outcome in ("success", "timeout", "failed", "ended") for o in out)
    for o in out:
        # minigrid's BeforeInstr says success exactly when the runtime saw both done, in order
        assert o.success == o.in_order == (o.outcome == "success"), o
        assert o.subtasks[0].served.startswith("goto_grey_key:v")
        if o.success:
            assert o.subtasks[1].served.startswith("pickup_blue_box:v")
            assert o.steps == sum(s.steps for s in o.subtasks)
    assert any(o.success for o in out)
    # the audit trail shows the switch of goal inside each successful episode
    switched = [e for e in agent.audit.episodes if len(e.versions) == 2]
    assert len(switched) >= sum(o.success for o in out)


def test_a_missing_task_and_a_timeout_are_outcomes_not_crashes(babyai_bank) -> None:
    from goalbank.adapters.babyai.missions import mission_env_factory

    from goalbank.runtime import Plan, SubTask

    bank, adapter = babyai_bank
    catalog = TaskCatalog.from_bank(bank, "prod")
    plan = RulePlanner().plan("go to the purple ball, then collect the blue cube", catalog)
    assert not plan.runnable and "go to the purple ball" in plan.missing[0]
    agent = GoalAgent(adapter, bank, num_envs=2, follow="prod")
    agent.set_task("goto_grey_key")
    env = mission_env_factory(choices=[{"instr": "goto", "color": "purple", "obj_type": "ball"},
                                       {"instr": "pickup", "color": "blue", "obj_type": "box"}], chain_length=2)
    out = run_missions(agent, SerialEnvPool(env, 2), [5, 6], RulePlanner(), catalog)
    assert [o.outcome for o in out] == ["missing", "missing"] and out[0].steps == 0
    short = Plan("go to the grey key", [SubTask("goto_grey_key", {"instr": "goto", "color": "grey", "obj_type": "key"},
                                                "go to the grey key", timeout=1)])

    class Fixed:
        name = "fixed"

        def plan(self, mission: str, catalog: TaskCatalog) -> Plan:
            return short

    pool = SerialEnvPool(mission_env_factory(subtasks=[{"instr": "goto", "color": "grey", "obj_type": "key"}]), 2)
    out = run_missions(agent, pool, [11, 12, 13, 14], Fixed(), catalog)
    timed_out = [o for o in out if o.outcome == "timeout"]
    assert timed_out and all(o.subtasks[0].status == "timeout" and o.steps == 1 for o in timed_out)


def test_slots_on_different_tasks_act_as_each_task_alone(babyai_bank) -> None:
    bank, adapter = babyai_bank
    from goalbank.adapters.babyai.missions import mission_env_factory

    pool = SerialEnvPool(mission_env_factory(subtasks=[{"instr": "goto", "color": "grey", "obj_type": "key"}]), 2)
    obs = [pool.reset(0, 1), pool.reset(1, 2)]
    mixed = GoalAgent(adapter, bank, num_envs=2, deterministic=True)
    mixed.set_task("goto_grey_key@prod", slots=[0])
    mixed.set_task("pickup_blue_box@prod", slots=[1])
    both = mixed.act(obs)
    for slot, task in ((0, "goto_grey_key@prod"), (1, "pickup_blue_box@prod")):
        alone = GoalAgent(adapter, bank, num_envs=2, deterministic=True)
        alone.set_task(task)
        assert alone.act(obs)[slot] == both[slot]


def test_the_llm_planner_calls_only_what_the_user_configures(babyai_bank) -> None:
    bank, _ = babyai_bank
    catalog = TaskCatalog.from_bank(bank, "prod")
    with pytest.raises(GoalbankError, match="no model configured"):
        LLMPlanner().plan("go to the grey key", catalog)
    prompts: list[str] = []

    def users_model(prompt: str) -> str:  # stands in for the user's own model or API client
        prompts.append(prompt)
        return 'Sure: ["goto_grey_key", "pickup_blue_box", "pickup_unicorn"]'

    plan = LLMPlanner(users_model).plan("walk over to the gray key, then collect the blue cube", catalog)
    assert "goto_grey_key" in prompts[0] and "collect the blue cube" in prompts[0]
    assert [s.task for s in plan.subtasks] == ["goto_grey_key", "pickup_blue_box"]
    assert plan.missing == ["'pickup_unicorn' (no such task in the bank)"]
    with pytest.raises(GoalbankError, match="not a JSON list"):
        LLMPlanner(lambda p: "I would go to the key").plan("x", catalog)


# ------------------------------------------------------------------------------------ CLI
def test_cli_run_task_mission_plan_and_video(babyai_bank, tmp_path: Path) -> None:
    bank, _ = babyai_bank
    r = run_cli("run", "pickup_blue_box", "--episodes", "6", "--envs", "3", "--json", "--audit",
                str(tmp_path / "a.jsonl"), "--video", str(tmp_path / "vid"), "--video-episodes", "1", bank=bank.root)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert len(out["episodes"]) == 6 and out["served"] == [bank.info("pickup_blue_box@prod").ref]
    assert len((tmp_path / "a.jsonl").read_text().splitlines()) == 6
    (gif,) = out["videos"]
    assert Path(gif).read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    r = run_cli("run", "--mission", "walk over to the gray key, then collect the blue cube", "--episodes", "4",
                "--json", bank=bank.root)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    assert [s["task"] for s in res["plan"]["subtasks"]] == ["goto_grey_key", "pickup_blue_box"]
    assert len(res["outcomes"]) == 4 and all(len(o["subtasks"]) == 2 for o in res["outcomes"])
    plan = tmp_path / "plan.toml"
    plan.write_text('[[subtask]]\ntask = "goto_grey_key"\n[[subtask]]\ntask = "pickup_red_unicorn"\n')
    r = run_cli("run", "--plan", str(plan), bank=bank.root)
    assert r.returncode == 1 and "pickup_red_unicorn" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("run", "--mission", "dance with the unicorn", bank=bank.root)
    assert r.returncode == 1 and "not understood" in r.stderr
    r = run_cli("run", bank=bank.root)
    assert r.returncode == 2 and "give one of" in r.stderr
    plan.write_text("not toml [")
    r = run_cli("run", "--plan", str(plan), bank=bank.root)
    assert r.returncode == 2 and "cannot read plan" in r.stderr


def test_mission_env_reports_each_sub_task_with_minigrid_verifiers() -> None:
    pytest.importorskip("minigrid")
    from goalbank.adapters.babyai.missions import make_mission_env

    env = make_mission_env(subtasks=[{"instr": "goto", "color": "grey", "obj_type": "key", "phrase": "a"},
                                     {"instr": "pickup", "color": "blue", "obj_type": "box", "phrase": "b"}])
    obs, _ = env.reset(seed=0)
    assert obs["mission"] == "a, then b" and type(env.instrs).__name__ == "BeforeInstr"
    _, _, _, _, info = env.step(0)
    assert set(info["subtask_status"]) == {"goto grey key", "pickup blue box"}
    with pytest.raises(ValueError, match="only the last"):
        make_mission_env(subtasks=[{"instr": "pickup", "color": "blue", "obj_type": "box"},
                                   {"instr": "goto", "color": "grey", "obj_type": "key"}])
    assert np.asarray(obs["image"]).shape == (7, 7, 3)


def test_a_plans_later_sub_tasks_are_fixed_at_the_episode_start(toy_bank) -> None:
    """Every goal an episode will serve is fixed when it starts: a later sub-task's alias moved
    mid-episode is picked up by the next episode, never by this one."""
    bank, adapter, _ = toy_bank
    left = load_task("toy_left")

    def put_left(text: str) -> int:
        return bank.put("toy_left", adapter.initial_goal({"kind": "text", "text": text}), prompt=left.prompt,
                        adapter="toy", policy_fingerprint=adapter.fingerprint, method="hand",
                        config={"task_spec": left.to_dict()}).version

    bank.tag(f"toy_left:v{put_left('left')}", "prod")
    agent = GoalAgent(adapter, bank, follow="prod")
    agent.set_task("toy_right")
    agent.begin_episode(0, seed=1, later_tasks=["toy_left"])
    bank.tag(f"toy_left:v{put_left('go left')}", "prod")  # moved while the episode runs
    assert agent.set_task("toy_left", slots=[0]).ref == "toy_left:v1"
    record = agent.end_episode(0, success=True)
    assert record.versions == ["toy_right:v1", "toy_left:v1"]
    agent.set_task("toy_right")
    agent.begin_episode(0, seed=2, later_tasks=["toy_left"])
    assert agent.set_task("toy_left", slots=[0]).ref == "toy_left:v2"
    assert [e["kind"] for e in agent.audit.events] == ["alias_moved"]


def test_cli_mission_input_errors_are_clear_and_run_nothing(babyai_bank, tmp_path: Path) -> None:
    bank, _ = babyai_bank
    audit = tmp_path / "audit.jsonl"
    cases = [
        (["--mission", "collect the blue cube, then walk over to the gray key"], "only a mission's last sub-task"),
        (["--mission", "walk over to the gray key", "--planner", "llm", "--llm-command", "no-such-model-cli"],
         "was not found"),
        (["--mission", "x", "--planner", "llm", "--llm-command", "'unbalanced"], "quoting"),
    ]
    plan = tmp_path / "plan.toml"
    plan.write_text('[[subtask]]\ntask = "goto_grey_key"\ntimeout = 0\n')
    cases.append((["--plan", str(plan)], "positive whole number"))
    for args, message in cases:
        r = run_cli("run", *args, "--audit", str(audit), bank=bank.root)
        assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
    assert not audit.exists()  # nothing ran, nothing was half-written
