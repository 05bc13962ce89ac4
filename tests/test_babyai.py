"""The embedded default: real minigrid BabyAI, the shipped pretrained policy, its adapter."""

from __future__ import annotations

import subprocess
import sys
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
import torch
from goalbank.adapters.babyai.adapter import WEIGHTS, BabyAIAdapter, read_card
from goalbank.adapters.babyai.env import TargetLevel, env_factory

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.config import TuneConfig
from goalbank.evaluate import evaluate_goal
from goalbank.optimize import optimize_goal
from goalbank.pairs import select_success
from goalbank.pools import SerialEnvPool
from goalbank.protocol import TrajectoryBatch
from goalbank.rollout import collect
from goalbank.tasks import available_tasks, load_task

ROOT = Path(__file__).resolve().parents[1]
BABYAI_TASKS = [n for n, p in available_tasks().items() if "babyai" in str(p)]


@pytest.fixture(scope="module")
def adapter() -> BabyAIAdapter:
    return BabyAIAdapter()


def test_shipped_weights_load_and_match_their_fingerprint(adapter: BabyAIAdapter) -> None:
    card = read_card(WEIGHTS)
    assert adapter.fingerprint == card["fingerprint"]
    assert card["pretrain"]["demos"] >= 10_000 and card["config"]["goal_dim"] == 384
    assert WEIGHTS.stat().st_size < 10_000_000
    n_params = sum(p.numel() for p in adapter.policy.parameters())
    assert 300_000 < n_params < 2_000_000
    code = "from goalbank.adapters.babyai.adapter import BabyAIAdapter; print(BabyAIAdapter().fingerprint)"
    other = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert other == adapter.fingerprint  # stable across processes


def test_fingerprint_changes_with_one_weight(tmp_path: Path, adapter: BabyAIAdapter) -> None:
    from goalbank.adapters.babyai.adapter import read_card as card
    from safetensors.torch import load_file, save_file

    tensors = load_file(str(WEIGHTS))
    tensors["out2.bias"] = tensors["out2.bias"].clone()
    tensors["out2.bias"][0] += 1e-3
    meta = {k: __import__("json").dumps(v) for k, v in card(WEIGHTS).items()}
    save_file(tensors, str(tmp_path / "w.safetensors"), metadata=meta)
    assert BabyAIAdapter(tmp_path / "w.safetensors").fingerprint != adapter.fingerprint


def test_text_goal_is_an_offline_unit_norm_minilm_embedding(adapter: BabyAIAdapter) -> None:
    g = adapter.initial_goal({"kind": "text", "text": "pick up the blue box"})
    assert g.shape == (384,) and abs(float(g.norm()) - 1) < 1e-5
    assert torch.equal(g, adapter.initial_goal({"kind": "text", "text": "pick up the blue box"}))
    user = adapter.initial_goal({"kind": "text", "text": "collect the blue cube"})
    assert 0.3 < float(g @ user) < 0.99  # related, but not the training phrase


def test_the_shipped_policy_follows_its_goal(adapter: BabyAIAdapter) -> None:
    spec = load_task("pickup_blue_box")
    right = evaluate_goal(
        adapter, spec, adapter.initial_goal({"kind": "text", "text": "pick up the blue box"}), "id", 300
    )
    wrong = evaluate_goal(
        adapter, spec, adapter.initial_goal({"kind": "text", "text": "pick up the red ball"}), "id", 300
    )
    assert right.estimate.lo > wrong.estimate.hi  # naming the right object matters, beyond the CIs


def test_strict_wrong_pickup_ends_the_episode() -> None:
    env = TargetLevel(color="blue", obj_type="box", num_dists=8, strict=True)
    env.reset(seed=3)
    assert env.mission == "pick up the blue box"
    from minigrid.core.world_object import Ball

    env.grid.set(*env.front_pos, Ball("red"))  # put a wrong object right in front, then pick it up
    env.instrs.reset_verifier(env)
    _, reward, terminated, _, _ = env.step(env.actions.pickup)
    assert terminated and reward == 0


def test_every_shipped_task_loads_with_user_phrasing() -> None:
    assert len(BABYAI_TASKS) >= 6
    kinds = set()
    for name in BABYAI_TASKS:
        spec = load_task(name)
        assert spec.family == "babyai" and spec.prompt["text"] != spec.canonical_prompt
        assert spec.eval["ood"].options["room_size"] > spec.eval["id"].options["room_size"]
        kinds.add(spec.env["instr"])
        env = env_factory(spec, {**spec.env, **spec.eval["id"].options})()
        env.reset(seed=spec.eval["id"].seeds.start)
        assert env.mission == spec.canonical_prompt
    assert kinds == {"pickup", "goto"}


@pytest.fixture(scope="module")
def rollouts(adapter: BabyAIAdapter):
    spec = load_task("pickup_blue_box")
    goal = adapter.initial_goal(spec.prompt)
    pool = SerialEnvPool(env_factory(spec, {**spec.env, **spec.train.options}), 32)
    trajs, _ = collect(
        adapter,
        pool,
        goal,
        list(range(160)),
        max_steps=spec.max_steps,
        scenario="train",
        goal_ref="prompt",
        salt="test",
    )
    return goal, trajs


def test_log_probs_match_the_acting_path_and_the_cache(adapter: BabyAIAdapter, rollouts) -> None:
    goal, trajs = rollouts
    batch = TrajectoryBatch.from_trajectories(trajs[:12])
    with torch.no_grad():
        full = adapter.log_probs(batch, goal)
        cached = adapter.log_probs(batch, goal, adapter.goal_independent_features(batch))
        assert torch.allclose(full, cached, atol=1e-6)
        # step by step through the acting path (recurrent state carried) gives the same log-probs
        t = trajs[3]
        h = adapter.initial_state(1)
        for k in range(t.length):
            logits, h = adapter.policy.step(
                torch.from_numpy(t.obs["image"][k : k + 1]),
                torch.from_numpy(t.obs["direction"][k : k + 1]),
                h,
                goal,
            )
            lp = torch.log_softmax(logits, -1)[0, int(t.actions["action"][k])]
            assert abs(float(lp) - float(full[3, k])) < 1e-4


def test_distinct_frames_give_the_padded_batch_log_probs_and_goal_gradient(adapter: BabyAIAdapter, rollouts) -> None:
    """The per-frame layers run once per distinct view; the result must not depend on that."""
    goal, trajs = rollouts
    batch = TrajectoryBatch.from_trajectories([*trajs[:10], trajs[2], trajs[2]])  # repeated views for sure
    feats = adapter.goal_independent_features(batch)
    assert feats[0].shape[0] < int(batch.mask.sum())  # some frames were shared
    spatial, d = adapter.policy.encode(batch.obs["image"], batch.obs["direction"])  # every padded step
    actions = batch.actions["action"].long().unsqueeze(-1)

    def padded(g: torch.Tensor) -> torch.Tensor:
        logp = torch.log_softmax(adapter.policy.sequence_logits(spatial, d, g), -1).gather(-1, actions).squeeze(-1)
        return (logp * batch.mask).sum()

    g1, g2 = goal.clone().requires_grad_(True), goal.clone().requires_grad_(True)
    (adapter.log_probs(batch, g1, feats) * batch.mask).sum().backward()
    padded(g2).backward()
    assert torch.allclose(g1.grad, g2.grad, rtol=1e-4, atol=1e-5)
    # one goal per row takes the other path: each row must get its own goal, not a neighbour's
    goals = torch.stack([goal * (1.0 - 0.1 * i) + 0.05 * i * torch.roll(goal, i) for i in range(len(batch.ids))])
    per_row = adapter.log_probs(batch, goals, feats)
    for i in range(len(batch.ids)):
        assert torch.allclose(per_row[i], adapter.log_probs(batch, goals[i], feats)[i], atol=1e-5), i
    assert not torch.allclose(per_row[0], adapter.log_probs(batch, goals[5], feats)[0], atol=1e-5)


def test_lookup_encoder_equals_the_conv_encoder(adapter: BabyAIAdapter, rollouts) -> None:
    """Rollouts run conv1 as table sums; it must be the same function of the view."""
    _, trajs = rollouts
    image = torch.as_tensor(np.concatenate([t.obs["image"] for t in trajs[:20]]))
    direction = torch.as_tensor(np.concatenate([t.obs["direction"] for t in trajs[:20]]))
    image[0, 0, 0] = torch.tensor([10, 5, 2])  # the largest kind, in a corner next to the padding
    spatial, d = adapter.policy.encode(image, direction)
    spatial_l, d_l = adapter.policy.lookup_encoder()(image, direction)
    assert torch.allclose(spatial, spatial_l, atol=1e-5) and torch.equal(d, d_l)
    # a wrapped layer (a LoRA conv, say) computes something else: no table then
    from goalbank.adapters.babyai.modeling_babyai import BabyAIPolicy

    wrapped = BabyAIPolicy(adapter.cfg)
    wrapped.conv1 = torch.nn.Sequential(wrapped.conv1)
    assert wrapped.lookup_encoder() is None


def test_view_memo_computes_each_unseen_view_once_and_stays_bounded() -> None:
    from goalbank.adapters.babyai.view_memo import ViewMemo

    computed: list[int] = []

    def compute(image: np.ndarray, direction: np.ndarray) -> torch.Tensor:
        computed.append(len(image))
        return torch.as_tensor(image.reshape(len(image), -1)[:, :2].astype(np.float32)) + torch.as_tensor(direction)[:, None]

    memo = ViewMemo(torch.zeros(3), max_views=3)
    views = np.arange(4 * 147, dtype=np.uint8).reshape(4, 7, 7, 3)
    dirs = np.array([0, 1, 2, 3])
    first = memo.features(views[:2], dirs[:2], compute)
    again = memo.features(views[[1, 0, 1]], dirs[[1, 0, 1]], compute)
    assert computed == [2] and torch.equal(again, first[[1, 0, 1]]) and memo.hits == 3
    memo.features(views[2:], dirs[2:], compute)  # 2 + 2 > 3 views: the memo starts again
    assert computed == [2, 2] and len(memo.rows) == 2


def test_rollout_session_reuses_views_and_acts_as_without_it(adapter: BabyAIAdapter, rollouts) -> None:
    """Inside a session each distinct view's features are computed once; the logits and the
    recurrent state must match a step that computes everything."""
    goal, trajs = rollouts
    slots = trajs[:8]
    steps = min(t.length for t in slots)
    state_a = state_b = adapter.initial_state(len(slots))
    with adapter.rollout_session(goal):
        memo = adapter.view_memo
        for k in range(steps):
            obs = {key: np.stack([t.obs[key][k] for t in slots]) for key in ("image", "direction")}
            with torch.no_grad():
                out_a = adapter.act(obs, state_a, goal, None)
            state_a = out_a.state
            with torch.no_grad():
                logits, state_b = adapter.policy.step(torch.as_tensor(obs["image"]), torch.as_tensor(obs["direction"]),
                                                      state_b, goal)
            assert torch.allclose(state_a, state_b, atol=1e-5), k
            assert np.array_equal(out_a.actions["action"], logits.argmax(-1).numpy()), k
        assert memo.hits > 0 and memo.hits + memo.misses == steps * len(slots)
        with pytest.raises(ValueError, match="goal changed"):
            adapter.act(obs, state_a, goal + 1.0, None)
    assert adapter.view_memo is None  # nothing outlives the session


def test_tuning_gives_gradients_to_the_goal_only(adapter: BabyAIAdapter, rollouts) -> None:
    goal, trajs = rollouts
    pairs = select_success([t.success for t in trajs], 20, seed=0)
    cfg = TuneConfig.resolve(adapter, overrides={"epochs": 5})
    res = optimize_goal(adapter, trajs, pairs, goal, cfg)
    # the goal's gradient reached it and pointed downhill: every step lowered the training loss
    # and moved the goal further from the prompt's
    losses = [row["loss"] for row in res.history]
    cos = [row["goal/cos_ref"] for row in res.history]
    assert len(losses) == cfg.epochs + 1 and res.stop_reason == "max_epochs"
    assert all(b < a for a, b in pairwise(losses)) and losses[-1] < losses[0] - 0.05
    assert abs(cos[0] - 1) < 1e-9 and all(b < a for a, b in pairwise(cos))
    assert not torch.equal(res.checkpoints[cfg.epochs], goal)
    # what comes back is the snapshot of the epoch chosen on held-out pairs
    assert torch.equal(res.goal, res.checkpoints[res.best_epoch])
    assert all(not p.requires_grad and p.grad is None for p in adapter.policy.parameters())
    assert BabyAIAdapter().fingerprint == adapter.fingerprint  # the weights were not touched


def test_short_tune_on_a_shipped_task_lands_in_the_bank(tmp_path: Path, adapter: BabyAIAdapter) -> None:
    cfg = TuneConfig.resolve(
        adapter,
        overrides={
            "iterations": 1,
            "rollouts": 120,
            "epochs": 10,
            "eval_episodes": 100,
            "val_episodes": 60,
            "preflight_episodes": 60,
        },
    )
    bank = GoalBank(tmp_path / "bank")
    report = tune(load_task("pickup_blue_box"), adapter, bank, cfg, log=lambda m: None)
    assert report.preflight["goal_matters"]
    infos = bank.infos("pickup_blue_box")
    assert infos[0].meta.method == "prompt" and infos[0].meta.adapter == "babyai"
    assert infos[0].meta.policy_fingerprint == adapter.fingerprint


def test_pretraining_smoke_run(tmp_path: Path) -> None:
    from goalbank.adapters.babyai.pretrain import main

    out = main(["--smoke", "--out", str(tmp_path / "w.safetensors")])
    card = read_card(out)
    assert card["pretrain"]["demos"] == 40 and card["training"]["epochs"] == 2
    assert BabyAIAdapter(out).fingerprint == card["fingerprint"]
    assert np.isfinite(card["training"]["final"]["loss"])


def test_the_python_api_imports_the_simulator_without_pygame_noise() -> None:
    """pygame warns about pkg_resources when minigrid imports it; the library silences exactly that."""
    code = (
        "import goalbank\n"
        "from goalbank.envs import env_factory\n"
        "from goalbank.tasks import load_task\n"
        "env = env_factory(load_task('pickup_yellow_key'), 'id')()\n"
        "env.reset(seed=0)\n"
        "import warnings\n"
        "warnings.warn('pkg_resources is deprecated (ours, after the import)', UserWarning)\n"
    )
    r = subprocess.run([sys.executable, "-W", "default", "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "pygame" not in r.stderr and "(ours, after the import)" in r.stderr  # only the import was quieted
