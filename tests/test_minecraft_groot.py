"""GROOT through MineStudio's own GrootPolicy (tiny config, random weights, no hub)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from goalbank.adapters.groot.adapter import GrootAdapter, load_adapter

from goalbank.errors import InvalidGoalError, NotFoundError
from goalbank.protocol import TrajectoryBatch
from tests.minecraft_support import tiny_groot, write_video

pytestmark = pytest.mark.minecraft

FRAME = 32


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A local checkpoint folder as `save_pretrained` writes it (what users download)."""
    folder = tmp_path_factory.mktemp("groot")
    tiny_groot().save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def adapter(checkpoint: Path) -> GrootAdapter:
    return load_adapter(None, checkpoint=str(checkpoint), frame_size=FRAME, chunk=4)


def batch(n: int = 3, t: int = 11, seed: int = 0) -> TrajectoryBatch:
    g = torch.Generator().manual_seed(seed)
    obs = {"image": torch.randint(0, 255, (n, t, FRAME, FRAME, 3), dtype=torch.uint8, generator=g)}
    actions = {
        "buttons": torch.randint(0, 8641, (n, t, 1), generator=g),
        "camera": torch.randint(0, 121, (n, t, 1), generator=g),
    }
    return TrajectoryBatch(obs, actions, torch.ones(n, t, dtype=torch.bool), [f"e{i}" for i in range(n)])


def test_loads_local_checkpoint_and_fingerprints_weights(adapter: GrootAdapter, checkpoint: Path) -> None:
    assert adapter.goal_shape == (64,)
    assert adapter.config()["policy"]["backbone"] == "test_vit"
    again = load_adapter(None, checkpoint=str(checkpoint), frame_size=FRAME)
    assert again.fingerprint == adapter.fingerprint  # same weights, same fingerprint
    changed = tiny_groot()
    with torch.no_grad():
        next(changed.pi_head["camera"].parameters()).view(-1)[0] += 1e-3
    assert GrootAdapter(changed, source="x", frame_size=FRAME).fingerprint != adapter.fingerprint
    other_frame = GrootAdapter(tiny_groot(), source="x", frame_size=48)
    assert other_frame.fingerprint != GrootAdapter(tiny_groot(), source="x", frame_size=FRAME).fingerprint


def test_missing_checkpoint_and_unreachable_hub_say_what_to_download(tmp_path: Path, monkeypatch) -> None:
    with pytest.raises(NotFoundError, match="does not exist") as e:
        load_adapter(None, checkpoint=str(tmp_path / "nope"))
    assert "huggingface-cli download CraftJarvis/MineStudio_GROOT.18w_EMA" in e.value.hint
    (tmp_path / "empty").mkdir()
    with pytest.raises(NotFoundError, match=r"lacks config\.json"):
        load_adapter(None, checkpoint=str(tmp_path / "empty"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(NotFoundError, match="cannot fetch") as e:
        load_adapter(None, checkpoint="CraftJarvis/MineStudio_GROOT.18w_EMA")
    assert "-O checkpoint=" in e.value.hint


def test_log_probs_match_the_policys_own_head_step_by_step(adapter: GrootAdapter) -> None:
    """Reference: GROOT's inference route, z from condition_cache at its native (1, 1, C) shape
    (one frame per call, memory carried), then pi_head.logprob."""
    b = batch(n=1, t=6)
    goal = torch.randn(64)
    policy = adapter.policy
    ref, memory = [], None
    policy.condition_cache["ref"] = {"posterior_dist": {"z": goal.view(1, 1, 64)}, "prior_dist": {}}
    try:
        with torch.no_grad():
            for t in range(6):
                policy.decoder.first = torch.zeros(1, 1, dtype=torch.bool)
                lat, memory = policy(
                    {"image": b.obs["image"][:, t : t + 1].float(), "ref_video_path": "ref"}, memory
                )
                acts = {k: v[:, t : t + 1] for k, v in b.actions.items()}
                ref.append(policy.pi_head.logprob(acts, lat["pi_logits"]))
    finally:
        del policy.condition_cache["ref"]
        del policy.decoder.first
    ours = adapter.log_probs(b, goal)
    assert ours.shape == (1, 6)
    torch.testing.assert_close(ours, torch.cat(ref, dim=1), atol=1e-4, rtol=0)


def test_chunked_equals_step_by_step_and_cache_is_exact(adapter: GrootAdapter) -> None:
    b, goal = batch(), torch.randn(64)
    chunked = adapter.log_probs(b, goal)
    adapter.chunk = 1
    try:
        stepwise = adapter.log_probs(b, goal)
    finally:
        adapter.chunk = 4
    torch.testing.assert_close(chunked, stepwise, atol=1e-4, rtol=0)
    feats = adapter.goal_independent_features(b)
    assert feats.shape[:3] == (3, 11, 64)
    assert torch.equal(adapter.log_probs(b, goal, feats), chunked)
    # the swap is undone: the real backbone is back, nothing left in the cache
    assert type(adapter.policy.backbone).__name__ != "_Features" and not adapter.policy.condition_cache
    assert not hasattr(adapter.policy.decoder, "first")


def test_gradients_reach_only_the_goal(adapter: GrootAdapter) -> None:
    b = batch()
    goal = torch.randn(64, requires_grad=True)
    adapter.log_probs(b, goal, adapter.goal_independent_features(b)).sum().backward()
    assert goal.grad is not None and goal.grad.abs().sum() > 0
    assert all(p.grad is None and not p.requires_grad for p in adapter.policy.parameters())
    assert not adapter.policy.training  # LatentSpace would sample in train mode


def test_initial_goal_is_groots_video_encoding(adapter: GrootAdapter, tmp_path: Path) -> None:
    video = write_video(tmp_path / "collect_obsidian.mp4")
    goal = adapter.initial_goal({"kind": "text", "text": "mine obsidian", "video": str(video)})
    with torch.no_grad():
        ref = adapter.policy.encode_video(str(video), resolution=(FRAME, FRAME))["posterior_dist"]["z"]
    assert goal.shape == (64,) and torch.equal(goal, ref.reshape(64))
    assert torch.equal(adapter.initial_goal({"kind": "video", "path": str(video)}), goal)  # deterministic
    # a bare file name is looked up in the user's folder of reference videos
    adapter.videos = str(tmp_path)
    try:
        assert torch.equal(
            adapter.initial_goal({"kind": "text", "video": "/elsewhere/collect_obsidian.mp4"}), goal
        )
    finally:
        adapter.videos = None


def test_missing_video_and_wrong_goal_shape_fail_clearly(adapter: GrootAdapter) -> None:
    with pytest.raises(NotFoundError, match=r"collect_wood\.mp4") as e:
        adapter.initial_goal({"kind": "text", "text": "chop", "video": "/nowhere/collect_wood.mp4"})
    assert "GOALBANK_MINECRAFT_VIDEOS" in e.value.hint
    with pytest.raises(InvalidGoalError, match="no reference video"):
        adapter.initial_goal({"kind": "text", "text": "chop"})
    with pytest.raises(InvalidGoalError, match="takes"):
        adapter.log_probs(batch(), torch.zeros(512))


def test_act_samples_per_slot_and_resets_one_slot(adapter: GrootAdapter) -> None:
    from goalbank.rollout import action_generator

    frames = batch(n=3, t=1).obs["image"][:, 0].numpy()
    goal = torch.randn(64)
    out = adapter.act(
        {"image": frames}, adapter.initial_state(3), goal, [action_generator(s, "t") for s in (1, 2, 3)]
    )
    assert out.actions["buttons"].shape == (3, 1) and out.actions["camera"].dtype.name == "int64"
    # slot 1 alone, same seed: the same draw whatever else is in the batch
    solo = adapter.act({"image": frames[1:2]}, adapter.initial_state(1), goal, [action_generator(2, "t")])
    assert solo.actions["buttons"][0, 0] == out.actions["buttons"][1, 0]
    fresh = adapter.initial_state(3)
    reset = adapter.reset_state(out.state, 1)
    assert all(torch.equal(r[1], f[1]) for r, f in zip(reset, fresh, strict=True))
    assert any(not torch.equal(r[0], f[0]) for r, f in zip(reset, fresh, strict=True))
    env_action = adapter.env_action(out.actions, 0)
    assert set(env_action) == {"buttons", "camera"} and env_action["camera"].shape == (1,)


def test_half_precision_cache_is_smaller_and_close(checkpoint: Path) -> None:
    exact = load_adapter(None, checkpoint=str(checkpoint), frame_size=FRAME, chunk=4)
    half = load_adapter(None, checkpoint=str(checkpoint), frame_size=FRAME, chunk=4, feature_dtype="bfloat16")
    b, goal = batch(), torch.randn(64)
    f32, f16 = exact.goal_independent_features(b), half.goal_independent_features(b)
    assert f16.dtype == torch.bfloat16 and f16.element_size() * 2 == f32.element_size()
    ref = exact.log_probs(b, goal, f32)
    approx = half.log_probs(b, goal, f16)
    assert not torch.equal(ref, approx)
    torch.testing.assert_close(approx, ref, atol=0.1, rtol=0.01)
    with pytest.raises(InvalidGoalError, match="feature_dtype"):
        load_adapter(None, checkpoint=str(checkpoint), feature_dtype="int8")


def test_bfloat16_placement_is_the_same_policy_with_close_log_probs(checkpoint: Path) -> None:
    """-O dtype=bfloat16: MineStudio's float32 weights run under autocast (as MineStudio trains
    in bf16), the fingerprint is unchanged, log-probs stay within rounding, gradients reach the
    float32 goal, and acting runs."""
    exact = load_adapter(None, checkpoint=str(checkpoint), frame_size=FRAME, chunk=4)
    low = load_adapter(None, checkpoint=str(checkpoint), frame_size=FRAME, chunk=4, dtype="bfloat16")
    assert low.fingerprint == exact.fingerprint
    assert low.placement.dtype == torch.bfloat16
    b = batch()
    goal = torch.randn(64, generator=torch.Generator().manual_seed(1)).requires_grad_(True)
    ref = exact.log_probs(b, goal.detach())
    approx = low.log_probs(b, goal)
    assert approx.dtype == torch.float32
    torch.testing.assert_close(approx.detach(), ref, atol=0.5, rtol=0.05)
    approx.sum().backward()
    assert goal.grad is not None and torch.isfinite(goal.grad).all()
    out = low.act({"image": b.obs["image"][:, 0].numpy()}, low.initial_state(3), goal.detach(),
                  [torch.Generator().manual_seed(i) for i in range(3)])
    assert out.actions["buttons"].shape == (3, 1)
