"""OpenVLA-style adapter on a tiny model of the same shape (Llama causal LM, 256 action tokens at
the top of the vocabulary, image patches after BOS): exact log-probs and a tune step."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from goalbank.adapters.openvla.adapter import OpenVLAAdapter, load_adapter
from goalbank.adapters.openvla.modeling_openvla import ActionTokenizer
from goalbank.adapters.openvla.tiny import TinyOpenVLAConfig, write_tiny_openvla

from goalbank.envs import env_factory
from goalbank.errors import MissingDependencyError
from goalbank.logprobs import TrajectoryLogProbs
from goalbank.optimize import tune_offline
from goalbank.pairs import Pairs
from goalbank.pools import SerialEnvPool
from goalbank.protocol import Trajectory, TrajectoryBatch
from goalbank.rollout import collect
from goalbank.tasks import load_task

pytestmark = pytest.mark.lerobot


@pytest.fixture(scope="module")
def spec():
    return dataclasses.replace(load_task("pusht"), max_steps=6)


@pytest.fixture(scope="module")
def adapter(tmp_path_factory: pytest.TempPathFactory, spec) -> OpenVLAAdapter:
    # PushT acts in 2-D; the token layout is OpenVLA's (the tests of 7 tokens per step use the model below)
    ck = write_tiny_openvla(
        tmp_path_factory.mktemp("ovla"),
        TinyOpenVLAConfig(action_dim=2),
        action_low=(0.0, 0.0),
        action_high=(512.0, 512.0),
    )
    return load_adapter(spec, checkpoint=str(ck))


@pytest.fixture(scope="module")
def seven(tmp_path_factory: pytest.TempPathFactory, spec) -> OpenVLAAdapter:
    return load_adapter(spec, checkpoint=str(write_tiny_openvla(tmp_path_factory.mktemp("ovla7"))))


@pytest.fixture(scope="module")
def trajs(adapter: OpenVLAAdapter, spec) -> list[Trajectory]:
    pool = SerialEnvPool(env_factory(spec, "train"), 4)
    try:
        out, _ = collect(
            adapter,
            pool,
            adapter.initial_goal(spec.prompt),
            list(range(8)),
            max_steps=6,
            scenario="t",
            goal_ref="prompt",
            salt="test",
        )
    finally:
        pool.close()
    return out


def test_action_tokens_are_the_top_256_vocabulary_ids() -> None:
    at = ActionTokenizer(vocab_size=1000)
    ids = at.encode(np.linspace(-1.5, 1.5, 101))
    assert ids.min() == 1000 - 256 and ids.max() == 999 and at.first_id == 744
    x = np.random.default_rng(0).uniform(-1, 1, 500)
    assert np.abs(at.decode(at.encode(x)) - x).max() <= 2 / 255 + 1e-9  # within one bin
    assert at.decode(np.array([3])) == at.centers[-1]  # a non-action id clips, like OpenVLA's decode


def test_soft_prompt_replaces_exactly_the_instruction_span(seven: OpenVLAAdapter, spec) -> None:
    s, e = seven._span
    words = seven.tokenizer.convert_ids_to_tokens(seven._ids[s:e].tolist())
    assert " ".join(words) == "push the t - shaped block onto the t target"
    goal = seven.initial_goal(spec.prompt)
    patches = torch.zeros(1, 16, 32)
    emb = seven.model.get_input_embeddings()
    prefix = seven.prefix_embeds(patches, goal + 1.0)[0]
    n_pre = 1 + 16  # BOS, then the patches (OpenVLA splices them right after BOS)
    text = emb(seven._ids)
    assert torch.equal(prefix[n_pre : n_pre + s], text[:s]) and torch.equal(prefix[n_pre + e :], text[e:])
    assert torch.equal(prefix[n_pre + s : n_pre + e], goal + 1.0)
    assert torch.equal(prefix[0], emb.weight[seven.tokenizer.bos_token_id])


def test_exact_log_probs_match_a_hand_computation(seven: OpenVLAAdapter, spec) -> None:
    """Teacher-forced batch log-probs == token-by-token log_softmax over the full vocabulary,
    fed with the prompt's own ids (no goal splicing at all)."""
    g = torch.Generator().manual_seed(0)
    imgs = torch.randint(0, 256, (3, 1, 3, 40, 40), generator=g, dtype=torch.uint8)  # 3 steps, 1 traj
    vocab = seven.actions.vocab_size
    tokens = torch.randint(vocab - 256, vocab, (1, 3, 7), generator=g)
    batch = TrajectoryBatch(
        obs={"observation.image": imgs.permute(1, 0, 2, 3, 4)},
        actions={"tokens": tokens},
        mask=torch.ones(1, 3, dtype=torch.bool),
        ids=["x"],
    )
    with torch.no_grad():
        got = seven.log_probs(batch, seven.initial_goal(spec.prompt))
        lm, emb = seven.model.language_model, seven.model.get_input_embeddings()
        for t in range(3):
            patches = seven.patches({"observation.image": imgs[t].numpy()})
            ids = torch.cat([seven._bos, seven._ids])
            expected = 0.0
            for j in range(7):
                seq = torch.cat([emb(ids[:1]), patches[0], emb(ids[1:]), emb(tokens[0, t, :j])])
                logits = lm(inputs_embeds=seq.unsqueeze(0)).logits[0, -1]
                expected += float(torch.log_softmax(logits.double(), dim=-1)[tokens[0, t, j]])
            assert got.shape == (1, 3)
            assert abs(float(got[0, t]) - expected) < 1e-4
    assert float(got.sum()) < -7 * 3 * 2  # far from free: a random model spreads mass over ~300 ids


def test_a_tune_step_changes_the_goal_and_lowers_the_loss(
    adapter: OpenVLAAdapter,
    trajs: list[Trajectory],
    spec,
) -> None:
    g_ref = adapter.initial_goal(spec.prompt)
    pairs = Pairs(
        chosen=(0, 1, 2, 3),
        rejected=(4, 5, 6, 7),
        mode="test",
        n_candidates_chosen=4,
        n_candidates_rejected=4,
    )
    res = tune_offline(adapter, trajs, pairs, g_ref, {"lr": 1e-2, "epochs": 4, "holdout": 0.0, "beta": 0.3})
    losses = [row["loss"] for row in res.history]
    assert losses[0] == pytest.approx(np.log(2), abs=1e-6)  # at g = g_ref the DPO margin is zero
    assert losses[-1] < losses[0] and res.best_epoch > 0
    assert not torch.equal(res.goal, g_ref) and res.goal.shape == g_ref.shape
    assert res.history[-1]["logps/chosen_delta"] > res.history[-1]["logps/rejected_delta"]


def test_rollout_actions_are_decoded_tokens(adapter: OpenVLAAdapter, trajs: list[Trajectory]) -> None:
    t = trajs[0]
    assert t.actions["tokens"].shape == (6, 2) and t.actions["tokens"].dtype == np.int64
    np.testing.assert_allclose(
        t.actions["action"], (adapter.actions.decode(t.actions["tokens"]) + 1) / 2 * 512, rtol=1e-5
    )
    assert adapter.likelihood == "exact" and adapter.tuning_defaults["beta"] == 0.3


def test_openvla_itself_cannot_be_fetched_and_says_so(spec, tmp_path: Path) -> None:
    with pytest.raises(MissingDependencyError) as e:
        load_adapter(spec)  # openvla/openvla-7b
    assert "OpenVLA-7B cannot be fetched" in (e.value.hint or "")
    remote = tmp_path / "openvla-7b"
    remote.mkdir()
    (remote / "config.json").write_text(
        json.dumps({"model_type": "openvla", "auto_map": {"AutoConfig": "x"}})
    )
    with pytest.raises(MissingDependencyError, match="trust_remote_code"):
        load_adapter(spec, checkpoint=str(remote))


def test_bfloat16_placement_keeps_the_policy_and_its_log_probs(tmp_path: Path, spec, trajs) -> None:
    """-O dtype=bfloat16: same fingerprint, the soft prompt's log-probs within rounding, gradients
    reach the float32 goal."""
    ck = write_tiny_openvla(tmp_path / "ovla", TinyOpenVLAConfig(action_dim=2), action_low=(0.0, 0.0),
                            action_high=(512.0, 512.0))
    exact = load_adapter(spec, checkpoint=str(ck))
    low = load_adapter(spec, checkpoint=str(ck), dtype="bfloat16")
    assert low.fingerprint == exact.fingerprint and low.build_options["dtype"] == "bfloat16"
    goal = exact.initial_goal(spec.prompt).requires_grad_(True)
    ref = TrajectoryLogProbs(exact, trajs, 4, normalize=True)(goal.detach())
    got = TrajectoryLogProbs(low, trajs, 4, normalize=True)(goal)
    assert got.dtype == torch.float32 and float((got.detach() - ref).abs().max()) < 0.15
    got.sum().backward()
    assert goal.grad is not None and torch.isfinite(goal.grad).all()
