"""The Minecraft collector: real MinecraftSim and MineStudio callbacks over a FAKE engine
(tests/minecraft_support.py), the up-front simulator check, and a full PGT iteration."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from goalbank.adapters.minecraft.env import MinecraftTaskEnv, env_factory

from goalbank.errors import MissingDependencyError, TaskSpecError
from goalbank.tasks import load_task
from tests.minecraft_support import TARGET, fake_engine, tiny_groot, write_video

pytestmark = pytest.mark.minecraft

OPTIONS = {
    "init_commands": ["/time set day"],
    "init_inventory": [{"slot": 0, "type": "diamond_pickaxe", "quantity": 1}],
    "summon_mobs": [{"name": "sheep", "number": 2, "range_x": [-3, 3], "range_z": [-3, 3]}],
    "masked_actions": {"inventory": 0},
    "rewards": [
        {"event": "mine_block", "identity": "ob", "objects": [TARGET], "reward": 1.0, "max_reward_times": 2}
    ],
    "success_reward": 1.0,
}


def attack_action(sim_env: MinecraftTaskEnv) -> dict:
    """The agent-format action whose env form presses attack (found through MineStudio's own mapping)."""
    for b in range(8641):
        env = sim_env.sim.agent_action_to_env_action({"buttons": np.array([b]), "camera": np.array([60])})
        if (
            int(np.asarray(env["attack"]).reshape(-1)[0]) == 1
            and sum(int(np.asarray(v).sum()) for k, v in env.items() if k not in ("camera", "attack")) == 0
        ):
            return {"buttons": np.array([b]), "camera": np.array([60])}
    raise AssertionError("no attack-only button combination")


def test_collector_runs_minestudio_callbacks_and_keeps_model_frames(monkeypatch) -> None:
    with fake_engine(monkeypatch) as engine:
        env = MinecraftTaskEnv(OPTIONS, max_steps=30, obs_size=(32, 32))
        obs, _ = env.reset(seed=7)
        fake = engine.instances[-1]
        assert obs["image"].shape == (32, 32, 3) and obs["image"].dtype == np.uint8  # the policy's resolution
        assert fake.world_seed == 7
        assert "/time set day" in fake.commands
        assert any(c.startswith("/replaceitem entity @p") and "diamond_pickaxe" in c for c in fake.commands)
        assert sum("summon minecraft:sheep" in c for c in fake.commands) == 2
        action = attack_action(env)
        sent = {k: v.copy() for k, v in action.items()}
        total, steps = 0.0, 0
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(action)
            total += r
            steps += 1
            done = term or trunc
        assert {k: v.tolist() for k, v in action.items()} == {
            k: v.tolist() for k, v in sent.items()
        }  # not mutated
        assert steps == 30  # the task's max_steps
        assert fake.mined >= 2 and total == 2.0  # RewardsCallback's cap (max_reward_times)
        assert info["success"] and info["return"] == 2.0
        assert all(int(np.asarray(a["inventory"]).reshape(-1)[0]) == 0 for a in fake.actions)  # masked
        # the next episode: a new world seed, the scene set up again, the reward count restarted
        env.reset(seed=8)
        assert fake.world_seed == 8 and fake.resets >= 2
        env.close()


def test_env_factory_is_picklable_and_requires_rewards() -> None:
    import pickle

    spec = load_task("obsidian")
    factory = env_factory(spec, {**spec.env, "obs_size": [32, 32]})
    env = pickle.loads(pickle.dumps(factory))()  # worker processes receive it pickled
    assert env.obs_size == (32, 32) and env.max_steps == spec.max_steps
    with pytest.raises(TaskSpecError, match=r"no \[\[env\.rewards\]\]"):
        env_factory(spec, {"biomes": ["plains"]})


def test_without_the_engine_tune_obsidian_fails_at_once(tmp_path: Path) -> None:
    from goalbank.bank.store import GoalBank

    env = {
        "GOALBANK_HOME": str(tmp_path / "bank"),
        "MINESTUDIO_DIR": str(tmp_path / "ms"),
        "PATH": "/usr/bin:/bin",
    }
    proc = subprocess.run(
        [sys.executable, "-m", "goalbank.cli.app", "tune", "obsidian"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Minecraft simulator cannot run here" in proc.stderr and "engine is not downloaded" in proc.stderr
    assert "goalbank[minecraft]" in proc.stderr and "download_engine" in proc.stderr
    bank = GoalBank(tmp_path / "bank")  # where GOALBANK_HOME pointed the CLI
    assert bank.tasks() == [] and bank.storage.list("tasks") == []  # no version, not even a task folder
    assert not (tmp_path / "ms").exists()  # MineStudio's makedirs side effect never ran


def test_missing_engine_is_reported_before_minecraftsim_can_prompt(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("MINESTUDIO_DIR", str(tmp_path))
    env = MinecraftTaskEnv(OPTIONS, max_steps=5, obs_size=(32, 32))
    with pytest.raises(MissingDependencyError, match=r"mcprec-6\.13\.jar"):
        env.reset(seed=0)  # MineStudio's own check would call input() here


def test_one_full_pgt_iteration_on_minecraft_rollouts_stores_a_goal(tmp_path: Path, monkeypatch) -> None:
    """`tune` into a bank, then `eval --all` re-runs the stored goals on the same seeds, and
    `goalbank.load` hands the goal to deployment."""
    import goalbank
    from goalbank.algorithm import tune
    from goalbank.bank.store import GoalBank
    from goalbank.config import TuneConfig
    from goalbank.evaluate import evaluate_bank
    from goalbank.records import RolloutSet
    from goalbank.registry import get_family

    video = write_video(tmp_path / "collect_obsidian.mp4")
    spec = dataclasses.replace(load_task("obsidian"), max_steps=12)
    tiny_groot().save_pretrained(tmp_path / "ckpt")
    options = {"checkpoint": str(tmp_path / "ckpt"), "frame_size": 32, "chunk": 4, "videos": str(tmp_path)}
    adapter = get_family("groot").build_adapter(None, options)  # as `goalbank tune -O ...` builds it
    assert Path(spec.prompt["video"]).name == video.name
    cfg = TuneConfig(
        iterations=1,
        rollouts=12,
        pairs=3,
        pair_mode="top_bottom",
        epochs=5,
        eval_episodes=6,
        val_episodes=4,
        preflight_episodes=0,
        envs=4,
        checkpoint_select="heldout_loss",
        holdout=0.0,
        lr=0.1,
    )
    bank = GoalBank(tmp_path / "bank")
    with fake_engine(monkeypatch):
        report = tune(spec, adapter, bank, cfg, run_dir=tmp_path / "run", log=lambda *a: None)
        results = evaluate_bank(bank, envs=4)  # what `goalbank eval --all` runs
    rollouts = RolloutSet(next((tmp_path / "run").glob("iter-1/rollouts*")))
    trajs = rollouts.load()
    assert len(trajs) == 12 and trajs[0].obs["image"].shape[1:] == (32, 32, 3)
    assert trajs[0].obs["image"].dtype == np.uint8 and set(trajs[0].actions) == {"buttons", "camera"}
    assert len({t.ret for t in trajs}) > 1  # the fake world gives a preference signal
    assert rollouts.manifest()["adapter_config"]["frame_size"] == 32
    versions = bank.versions("obsidian")
    assert versions, report.notes
    meta = bank.info(f"obsidian:v{versions[-1]}").meta
    assert meta.adapter == "groot" and meta.policy_fingerprint == adapter.fingerprint
    assert meta.config["adapter_config"]["frame_size"] == 32 and meta.method == "pgt-dpo"
    assert meta.config["adapter_options"] == options  # recorded by the engine, from the adapter
    assert tuple(bank.get(f"obsidian:v{versions[-1]}").goal.shape) == (64,)
    (result,) = results
    assert result.error is None and result.splits and all(sp.verdict == "ok" for sp in result.splits)
    assert all(sp.changed_episodes == 0 for sp in result.splits)  # the same episodes, replayed exactly
    goal, info = goalbank.load("obsidian", bank, policy=adapter)
    assert goal.shape == (64,) and info["adapter"] == "groot"
    # without the engine (this machine), eval reports the task as failed instead of hanging
    monkeypatch.setenv("MINESTUDIO_DIR", str(tmp_path / "no-engine"))
    (offline,) = evaluate_bank(bank, envs=4)
    assert offline.status == "error" and "simulator cannot run here" in offline.error and offline.failed


def test_worker_processes_collect_the_same_episodes_as_in_process(monkeypatch) -> None:
    import torch
    from goalbank.adapters.groot.adapter import GrootAdapter

    from goalbank.pools import SerialEnvPool
    from goalbank.pools.process import ProcessEnvPool
    from goalbank.rollout import collect
    from tests.minecraft_support import FakeEngineEnvFactory

    adapter = GrootAdapter(tiny_groot(), source="test", frame_size=32, chunk=4)
    factory = FakeEngineEnvFactory(OPTIONS, max_steps=6, obs_size=(32, 32))
    goal = torch.randn(64)
    kw = {"max_steps": 6, "scenario": "train", "goal_ref": "test", "salt": "w"}
    with fake_engine(monkeypatch):
        local = FakeEngineEnvFactory(OPTIONS, max_steps=6, obs_size=(32, 32), install=False)
        serial = collect(adapter, SerialEnvPool(local, 2), goal, [1, 2, 3], **kw)[0]
    pool = ProcessEnvPool(factory, 3, 2)
    try:
        parallel = collect(adapter, pool, goal, [1, 2, 3], **kw)[0]
    finally:
        pool.close()
    for a, b in zip(serial, parallel, strict=True):
        assert np.array_equal(a.obs["image"], b.obs["image"]) and np.array_equal(
            a.actions["buttons"], b.actions["buttons"]
        )
        assert a.ret == b.ret


def test_ray_actors_collect_the_same_episodes(monkeypatch) -> None:
    """MineStudio runs its simulators in Ray actors; so can goalbank (`--pool ray`)."""
    import torch
    from goalbank.adapters.groot.adapter import GrootAdapter

    from goalbank.pools import SerialEnvPool, make_pool
    from goalbank.rollout import collect
    from tests.minecraft_support import FakeEngineEnvFactory

    adapter = GrootAdapter(tiny_groot(), source="test", frame_size=32, chunk=4)
    goal = torch.randn(64)
    kw = {"max_steps": 5, "scenario": "train", "goal_ref": "test", "salt": "r"}
    with fake_engine(monkeypatch):
        local = FakeEngineEnvFactory(OPTIONS, max_steps=5, obs_size=(32, 32), install=False)
        serial = collect(adapter, SerialEnvPool(local, 2), goal, [4, 5], **kw)[0]
    pool = make_pool(FakeEngineEnvFactory(OPTIONS, max_steps=5, obs_size=(32, 32)), 2, workers=2, kind="ray")
    try:
        assert type(pool).__name__ == "RayEnvPool"
        remote = collect(adapter, pool, goal, [4, 5], **kw)[0]
    finally:
        pool.close()
        import ray

        ray.shutdown()
    for a, b in zip(serial, remote, strict=True):
        assert np.array_equal(a.obs["image"], b.obs["image"]) and a.ret == b.ret


def test_people_ranked_task_collects_for_labelling_then_tunes_on_labels(tmp_path: Path, monkeypatch) -> None:
    """explore_climb: the first `tune` writes rollouts and videos to label and stops; the second
    tunes on the labels, reusing the very same rollouts."""
    import json

    from goalbank.adapters.groot.adapter import GrootAdapter

    from goalbank.bank.store import GoalBank
    from goalbank.config import TuneConfig
    from goalbank.errors import NoPreferenceSignalError
    from goalbank.labelled import tune_from_labels

    spec = dataclasses.replace(load_task("explore_climb"), max_steps=6)
    assert spec.ranking == "human"
    write_video(tmp_path / Path(spec.prompt["video"]).name)
    adapter = GrootAdapter(tiny_groot(), source="test", frame_size=32, chunk=4, videos=str(tmp_path))
    cfg = TuneConfig(rollouts=6, epochs=5, envs=3, holdout=0.0, lr=0.1, pairs=3)
    bank = GoalBank(tmp_path / "bank")
    with fake_engine(monkeypatch) as engine:
        with pytest.raises(NoPreferenceSignalError, match="6 rollouts are ready to label") as e:
            tune_from_labels(spec, adapter, bank, cfg, labels=None, log=lambda *a: None)
        assert "--labels" in e.value.hint
        assert bank.tasks() == []  # nothing stored before labels exist
        (run_dir,) = (tmp_path / "bank" / "runs" / "explore_climb").iterdir()
        sheet = [json.loads(line) for line in (run_dir / "to_label.jsonl").read_text().splitlines()]
        assert len(sheet) == 6 and all(Path(r["video"]).stat().st_size > 0 for r in sheet)
        labels = tmp_path / "labels.jsonl"
        ids = [r["id"] for r in sheet]
        labels.write_text(
            "".join(json.dumps({"chosen": ids[i], "rejected": ids[i + 3]}) + "\n" for i in range(3))
        )
        engines_before = len(engine.instances)
        out = tune_from_labels(spec, adapter, bank, cfg, labels=labels, log=lambda *a: None)
        assert len(engine.instances) == engines_before  # nothing re-collected
    assert out["version"] is not None and out["pairs"] == 3
    meta = bank.info(f"explore_climb:v{out['version']}").meta
    assert meta.method == "pgt-dpo-labelled" and meta.provenance["pair_mode"] == "labelled"
