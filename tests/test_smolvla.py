"""SmolVLA soft-prompt adapter on a tiny real SmolVLA (random weights, local VLM files, no hub).

The policy is LeRobot's own `SmolVLAPolicy`, saved and reloaded like a downloaded checkpoint;
rollouts are real gym-pusht episodes through LeRobot's env and processor path.
"""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from goalbank.adapters.smolvla.adapter import LANG_TOKENS, SmolVLAAdapter, load_adapter
from goalbank.adapters.smolvla.tiny import TinySmolVLAConfig, write_tiny_smolvla
from goalbank.adapters.soft_prompt import tokenizer_digest

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.config import TuneConfig
from goalbank.envs import env_factory
from goalbank.errors import GoalbankError, InvalidGoalError, MissingDependencyError, NotFoundError
from goalbank.logprobs import TrajectoryLogProbs
from goalbank.pools import SerialEnvPool
from goalbank.protocol import Trajectory, TrajectoryBatch
from goalbank.rollout import collect
from goalbank.tasks import load_task
from goalbank.trainables import assert_goal_only, freeze

pytestmark = pytest.mark.lerobot
TINY = TinySmolVLAConfig()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_smolvla(tmp_path_factory.mktemp("smolvla"), TINY)


@pytest.fixture(scope="module")
def spec():
    return dataclasses.replace(load_task("pusht"), max_steps=10)


@pytest.fixture(scope="module")
def adapter(checkpoint: Path, spec) -> SmolVLAAdapter:
    return load_adapter(spec, checkpoint=str(checkpoint))


@pytest.fixture(scope="module")
def trajs(adapter: SmolVLAAdapter, spec) -> list[Trajectory]:
    pool = SerialEnvPool(env_factory(spec, "train"), 2)
    try:
        out, _ = collect(
            adapter,
            pool,
            adapter.initial_goal(spec.prompt),
            [0, 1],
            max_steps=10,
            scenario="t",
            goal_ref="prompt",
            salt="test",
        )
    finally:
        pool.close()
    return out


def test_tiny_policy_is_lerobots_smolvla_with_the_prompt_as_goal(adapter: SmolVLAAdapter, spec) -> None:
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    assert isinstance(adapter.policy, SmolVLAPolicy)
    n = sum(p.numel() for p in adapter.policy.parameters())
    assert 100_000 < n < 1_000_000
    assert all(not p.requires_grad for p in adapter.policy.parameters())
    goal = adapter.initial_goal(spec.prompt)
    # the policy's own tokenizer (after the newline step) gives the rows of the embedding table
    ids = adapter.tokenizer(spec.prompt["text"] + "\n")["input_ids"]
    table = adapter.embedding_module().weight
    assert goal.shape == adapter.goal_shape == (len(ids), TINY.hidden)
    assert torch.equal(goal, table[torch.tensor(ids)])
    with pytest.raises(InvalidGoalError, match="tokens"):
        adapter.initial_goal({"kind": "text", "text": "turn on the stove"})  # a different length
    assert "surrogate" in adapter.likelihood and "4 shared (t, eps) draws" in adapter.likelihood


def test_rollouts_record_executed_chunks_and_are_paired_by_seed(
    adapter: SmolVLAAdapter,
    trajs: list[Trajectory],
    spec,
) -> None:
    t = trajs[0]
    assert t.length == 10 and t.obs["observation.image"].dtype == np.uint8
    assert t.obs["observation.image"].shape == (10, 3, 96, 96)
    starts = np.flatnonzero(t.actions["chunk_start"])
    assert starts.tolist() == list(range(0, 10, TINY.n_action_steps))
    # the env action is the postprocessor's un-normalised chunk action
    np.testing.assert_allclose(
        t.actions["action"], t.actions["action_norm"] * TINY.stats_std + TINY.stats_mean, rtol=1e-5
    )
    # an episode depends on its seed only, not on which episodes share the batch
    pool = SerialEnvPool(env_factory(spec, "train"), 1)
    try:
        alone, _ = collect(
            adapter,
            pool,
            adapter.initial_goal(spec.prompt),
            [1],
            max_steps=10,
            scenario="t",
            goal_ref="prompt",
            salt="test",
        )
    finally:
        pool.close()
    np.testing.assert_allclose(alone[0].actions["action_norm"], trajs[1].actions["action_norm"], atol=1e-5)


def test_soft_prompt_hook_gives_gradients_to_the_goal_only(
    adapter: SmolVLAAdapter,
    trajs: list[Trajectory],
    spec,
) -> None:
    params = freeze(adapter)
    emb = adapter.embedding_module()
    batch = TrajectoryBatch.from_trajectories(trajs)
    goal = adapter.initial_goal(spec.prompt).requires_grad_(True)
    # let the embedding table *ask* for a gradient: the hook replaces the instruction rows, so
    # none may arrive there (it would if the goal were added, or if the hook missed the call)
    emb.weight.requires_grad_(True)
    try:
        lp = adapter.log_probs(batch, goal)
        lp.sum().backward()
        assert emb.weight.grad is None or not emb.weight.grad.any()
    finally:
        emb.weight.requires_grad_(False)
        emb.weight.grad = None
    assert_goal_only(params, goal)
    assert goal.grad is not None and bool((goal.grad.abs().sum(dim=1) > 0).all())  # every token row
    assert not emb._forward_hooks  # removed after use
    # log-probs sit at chunk starts only
    starts = batch.actions["chunk_start"].bool() & batch.mask
    assert bool((lp.detach()[~starts] == 0).all()) and bool((lp.detach()[starts] < 0).all())


def test_goal_equal_to_the_prompt_embeddings_reproduces_the_unhooked_loss_exactly(
    adapter: SmolVLAAdapter,
    trajs: list[Trajectory],
    spec,
) -> None:
    group = adapter.goal_independent_features(TrajectoryBatch.from_trajectories(trajs))[0]
    inputs = {**group.inputs, "action": group.actions, "action_is_pad": group.is_pad}
    with torch.no_grad():
        plain = adapter.flow_losses(inputs, group.noise[0], group.time[0])
        goal = adapter.initial_goal(spec.prompt)
        with adapter.soft_prompt(goal, inputs[LANG_TOKENS]) as seen:
            hooked = adapter.flow_losses(inputs, group.noise[0], group.time[0])
        with adapter.soft_prompt(goal + 0.05, inputs[LANG_TOKENS]):
            moved = adapter.flow_losses(inputs, group.noise[0], group.time[0])
        after = adapter.flow_losses(inputs, group.noise[0], group.time[0])
    assert seen["calls"] == 1
    assert torch.equal(hooked, plain)
    assert not torch.allclose(moved, plain)  # the hook is live: another goal, another loss
    assert torch.equal(after, plain)  # and gone after the block


def test_two_adapters_in_one_process_do_not_interfere(
    adapter: SmolVLAAdapter,
    checkpoint: Path,
    trajs: list[Trajectory],
    spec,
) -> None:
    other = load_adapter(spec, checkpoint=str(checkpoint))
    assert other.fingerprint == adapter.fingerprint and other.policy is not adapter.policy
    batch = TrajectoryBatch.from_trajectories(trajs)
    goal = adapter.initial_goal(spec.prompt)
    with torch.no_grad():
        base = other.log_probs(batch, goal)
        feats = adapter.goal_independent_features(batch)
        g = feats[0]
        inputs = {**g.inputs, "action": g.actions, "action_is_pad": g.is_pad}
        own = adapter.flow_losses(inputs, g.noise[0], g.time[0])
        with adapter.soft_prompt(torch.randn_like(goal), inputs[LANG_TOKENS]):
            during = other.log_probs(batch, goal)  # adapter's hook is installed right now
            steered = adapter.flow_losses(inputs, g.noise[0], g.time[0])
    assert torch.equal(base, during)
    assert not torch.allclose(own, steered)
    never = pytest.raises(GoalbankError, match="never applied")
    with never, torch.no_grad(), adapter.soft_prompt(goal, inputs[LANG_TOKENS]):
        other.log_probs(batch, goal)  # a hook that never fires is an error, not a silent no-op
    with (
        pytest.raises(InvalidGoalError, match="shape"),
        adapter.soft_prompt(goal[:-1], feats[0].inputs[LANG_TOKENS]),
    ):
        pass
    assert not adapter.embedding_module()._forward_hooks


def test_surrogate_is_deterministic_under_fixed_seeds(
    adapter: SmolVLAAdapter,
    checkpoint: Path,
    trajs: list[Trajectory],
    spec,
) -> None:
    batch = TrajectoryBatch.from_trajectories(trajs)
    goal = adapter.initial_goal(spec.prompt)
    with torch.no_grad():
        a = adapter.log_probs(batch, goal)
        b = adapter.log_probs(batch, goal, adapter.goal_independent_features(batch))
    assert torch.equal(a, b)
    n0, t0 = adapter.draws("t-0", 0)
    n1, _ = adapter.draws("t-0", 1)
    n2, _ = adapter.draws("t-1", 0)
    assert torch.equal(n0, adapter.draws("t-0", 0)[0]) and torch.equal(t0, adapter.draws("t-0", 0)[1])
    assert not torch.equal(n0, n1) and not torch.equal(n0, n2)
    assert n0.shape == (4, TINY.chunk_size, 8) and bool(((t0 > 0.001 - 1e-7) & (t0 < 1.0)).all())
    reseeded = load_adapter(spec, checkpoint=str(checkpoint), surrogate_seed=1)
    with torch.no_grad():
        c = reseeded.log_probs(batch, goal)
    assert not torch.equal(a, c)
    assert reseeded.fingerprint != adapter.fingerprint  # surrogate settings are part of it


def test_fingerprint_covers_weights_config_and_tokenizer(
    adapter: SmolVLAAdapter,
    checkpoint: Path,
    spec,
    tmp_path: Path,
) -> None:
    cfg = adapter.config()
    assert cfg["tokenizer_sha256"] == tokenizer_digest(adapter.tokenizer)
    assert cfg["surrogate"]["draws"] == 4 and cfg["policy"]["chunk_size"] == TINY.chunk_size
    tok = copy.deepcopy(adapter.tokenizer)
    before = tokenizer_digest(tok)
    tok.add_tokens(["<goalbank-test-token>"])
    assert tokenizer_digest(tok) != before
    # the same weights written elsewhere (other paths, same bytes) fingerprint the same
    copy_dir = write_tiny_smolvla(tmp_path / "copy", TINY)
    assert load_adapter(spec, checkpoint=str(copy_dir)).fingerprint == adapter.fingerprint
    changed = load_adapter(spec, checkpoint=str(checkpoint))
    with torch.no_grad():
        next(changed.policy.parameters()).view(-1)[0] += 1.0
    assert changed.fingerprint != adapter.fingerprint
    assert load_adapter(spec, checkpoint=str(checkpoint), draws=2).fingerprint != adapter.fingerprint


def test_a_full_tune_iteration_on_pusht_stores_a_goal(
    adapter: SmolVLAAdapter,
    spec,
    tmp_path: Path,
) -> None:
    spec = dataclasses.replace(spec, max_steps=16)
    cfg = TuneConfig(
        iterations=1,
        rollouts=6,
        pairs=2,
        pair_mode="top_bottom",
        epochs=3,
        lr=1e-3,
        beta=0.3,
        holdout=0.0,
        eval_episodes=2,
        val_episodes=0,
        preflight_episodes=0,
        envs=3,
        logp_batch=4,
    )
    bank = GoalBank(tmp_path / "bank")
    report = tune(spec, adapter, bank, cfg, log=lambda _m: None)
    it = report.iterations[0]
    assert it["version"] is not None, report.notes
    assert bank.versions("pusht") == [1, 2]
    rec = bank.get(f"pusht:v{it['version']}")
    assert rec.meta.method == "pgt-dpo" and rec.meta.adapter == "smolvla"
    assert rec.meta.policy_fingerprint == adapter.fingerprint
    assert "flow-matching surrogate" in rec.meta.config["likelihood"]
    assert tuple(rec.goal.shape) == adapter.goal_shape
    assert not torch.equal(rec.goal, bank.get("pusht:v1").goal)
    assert bank.verify().ok


def test_missing_or_unreachable_checkpoints_fail_with_a_hint(spec, tmp_path: Path) -> None:
    with pytest.raises(NotFoundError, match="neither a local folder nor a hub id"):
        load_adapter(spec, checkpoint=str(tmp_path / "no" / "such" / "dir"))
    with pytest.raises(MissingDependencyError) as e:
        load_adapter(spec, checkpoint="lerobot/smolvla_base")
    assert "hf download lerobot/smolvla_base" in (e.value.hint or "")
    (tmp_path / "empty").mkdir()
    with pytest.raises(NotFoundError, match="not a LeRobot policy checkpoint"):
        load_adapter(spec, checkpoint=str(tmp_path / "empty"))
    with pytest.raises(GoalbankError, match="unknown smolvla option"):
        load_adapter(spec, checkpont="x")


def test_bfloat16_placement_keeps_the_policy_and_its_surrogate(checkpoint: Path, spec, adapter, trajs) -> None:
    """-O dtype=bfloat16: the same policy (fingerprint), LeRobot's preprocessor casts the inputs,
    the surrogate log-probs stay within rounding and gradients reach the float32 goal."""
    low = load_adapter(spec, checkpoint=str(checkpoint), dtype="bfloat16")
    assert low.fingerprint == adapter.fingerprint
    goal = adapter.initial_goal(spec.prompt).requires_grad_(True)
    ref = TrajectoryLogProbs(adapter, trajs, 2, normalize=True)(goal.detach())
    got = TrajectoryLogProbs(low, trajs, 2, normalize=True)(goal)
    assert got.dtype == torch.float32
    assert float((got.detach() - ref).abs().max()) < 0.1 * float(ref.abs().max()) + 0.05
    got.sum().backward()
    assert goal.grad is not None and torch.isfinite(goal.grad).all()
    pool = SerialEnvPool(env_factory(spec, "train"), 2)
    try:
        out, _ = collect(low, pool, goal.detach(), [0, 1], max_steps=4, scenario="t", goal_ref="prompt", salt="test")
    finally:
        pool.close()
    assert len(out) == 2
