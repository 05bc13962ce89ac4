"""The tuner: goal-only gradients, a known best goal, safeguards, offline use, Algorithm 1."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from goalbank.adapters.toy.adapter import ToyAdapter
from goalbank.adapters.toy.env import env_factory

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.config import TuneConfig
from goalbank.errors import GoalbankError, NoPreferenceSignalError
from goalbank.optimize import optimize_goal, tune_offline
from goalbank.pairs import load_labelled_pairs, select_success
from goalbank.pools import SerialEnvPool
from goalbank.protocol import TrajectoryBatch
from goalbank.rollout import collect
from goalbank.tasks import load_task, load_task_file
from tests.conftest import bank_state

PROMPT = torch.tensor([0.45, 0.2, 0, 0, 0, 0, 0, 0])


@pytest.fixture(scope="module")
def rollouts():
    adapter = ToyAdapter()
    trajs, _ = collect(
        adapter,
        SerialEnvPool(env_factory(None, {"length": 11, "slip": 0.25}), 16),
        PROMPT,
        list(range(300)),
        max_steps=20,
        scenario="train",
        goal_ref="prompt",
        salt="t",
    )
    return trajs


def _cfg(**kw) -> TuneConfig:
    return TuneConfig.resolve(ToyAdapter(), overrides={"epochs": 30, "pairs": 60, **kw})


def test_config_precedence() -> None:
    cfg = TuneConfig.resolve(ToyAdapter(), {"lr": 0.01, "epochs": 7}, {"epochs": 3, "beta": None})
    assert (cfg.lr, cfg.epochs, cfg.beta, cfg.rollouts) == (0.01, 3, 0.6, 200)  # cli > task > adapter > paper
    assert TuneConfig().lr == 1e-2 and TuneConfig().beta == 0.6 and TuneConfig().iterations == 10
    assert TuneConfig().stop_rule == "significance"  # the paper's fixed 3: stop_rule="fixed", iterations=3
    with pytest.raises(GoalbankError, match="pair_mode must be"):
        TuneConfig(pair_mode="best")
    with pytest.raises(GoalbankError, match="selection is now pair_mode"):
        TuneConfig.resolve(ToyAdapter(), {"selection": "success"})
    with pytest.raises(GoalbankError, match="unknown tuning options"):
        TuneConfig.resolve(overrides={"learning_rate": 1})


def test_tuning_moves_goal_toward_the_known_best_and_raises_winners() -> None:
    """A prompt that points the wrong way ("west"): coordinate 0 of the goal pushes right (the
    task), coordinate 1 left, the rest are inert, so the best goal is known."""
    adapter = ToyAdapter()
    west = torch.tensor([0.0, 0.3, 0, 0, 0, 0, 0, 0])
    trajs, _ = collect(
        adapter,
        SerialEnvPool(env_factory(None, {"length": 11, "slip": 0.0}), 16),
        west,
        list(range(600)),
        max_steps=20,
        scenario="train",
        goal_ref="prompt",
        salt="t",
    )
    pairs = select_success([t.success for t in trajs], 60, seed=0)
    assert 5 <= pairs.n_candidates_chosen < 60 and len(pairs) == 60  # rare successes, each met several times
    res = optimize_goal(adapter, trajs, pairs, west, _cfg(epochs=20))
    assert float(res.goal[0] - res.goal[1]) > float(west[0] - west[1]) + 0.3
    assert torch.equal(res.goal[2:], west[2:])  # inert coordinates get no gradient
    best = res.history[res.best_epoch]
    assert res.best_epoch > 0 and best["heldout/accuracy"] > 0.6
    assert best["logps/chosen_delta"] > 1.0  # preferred trajectories became more likely ...
    assert best["logps/rejected_delta"] < 0  # ... and rejected ones less
    assert {
        "rewards/chosen",
        "rewards/rejected",
        "rewards/accuracies",
        "rewards/margins",
        "logps/chosen",
        "logps/rejected",
        "goal/norm",
        "goal/cos_ref",
    } <= set(best)
    # the kept goal is the one with the lowest held-out loss
    assert res.best_epoch == min(range(len(res.history)), key=lambda e: res.history[e]["heldout/loss"])
    for m in adapter.modules():
        assert all(not p.requires_grad and p.grad is None for p in m.parameters())


def test_dpo_widens_the_margin_even_when_winners_fall(rollouts) -> None:
    """With a decent prompt DPO lowers winners' absolute likelihood while widening the margin
    (the pitfalls note's collapse pattern): the metrics must make that visible."""
    pairs = select_success([t.success for t in rollouts], 60, seed=0)
    res = optimize_goal(ToyAdapter(), rollouts, pairs, PROMPT, _cfg())
    last = res.history[-1]
    assert last["logps/chosen_delta"] - last["logps/rejected_delta"] > 1.0
    assert last["rewards/margins"] > 0 and last["rewards/accuracies"] > 0.5


class LeakyAdapter(ToyAdapter):
    """Re-enables a weight's gradient inside log_probs: the engine must refuse."""

    def log_probs(self, batch: TrajectoryBatch, goal: torch.Tensor, features=None) -> torch.Tensor:
        self.policy.head.weight.requires_grad_(True)
        return super().log_probs(batch, goal, features)


def test_gradient_reaching_the_policy_is_refused(rollouts) -> None:
    pairs = select_success([t.success for t in rollouts], 20, seed=0)
    with pytest.raises(GoalbankError, match="policy parameter"):
        optimize_goal(LeakyAdapter(), rollouts, pairs, PROMPT, _cfg(epochs=2))


def test_cache_hook_gives_identical_log_probs(rollouts) -> None:
    adapter = ToyAdapter()
    batch = TrajectoryBatch.from_trajectories(rollouts[:20])
    feats = adapter.goal_independent_features(batch)
    with torch.no_grad():
        assert torch.allclose(adapter.log_probs(batch, PROMPT, feats), adapter.log_probs(batch, PROMPT, None))
    pairs = select_success([t.success for t in rollouts], 20, seed=0)
    a = optimize_goal(adapter, rollouts, pairs, PROMPT, _cfg(epochs=5))
    b = optimize_goal(adapter, rollouts, pairs, PROMPT, _cfg(epochs=5), use_cache=False)
    assert torch.allclose(a.goal, b.goal, atol=1e-6)


def test_trust_region_and_collapse(rollouts) -> None:
    adapter = ToyAdapter()
    pairs = select_success([t.success for t in rollouts], 60, seed=0)
    res = optimize_goal(adapter, rollouts, pairs, PROMPT, _cfg(lr=0.5, trust_region=0.25, holdout=0))
    for row in res.history:
        assert abs(row["goal/norm"] - float(PROMPT.norm())) <= 0.25 * float(PROMPT.norm()) + 1e-5
    collapsed = optimize_goal(adapter, rollouts, pairs, PROMPT, _cfg(lr=3.0, collapse_nats=0.01, epochs=50))
    assert collapsed.stop_reason == "collapse" and len(collapsed.history) < 50


def test_losses_all_run_and_bc_is_available(rollouts) -> None:
    pairs = select_success([t.success for t in rollouts], 40, seed=0)
    for loss in ("dpo", "ipo", "slic", "bc"):
        res = optimize_goal(ToyAdapter(), rollouts, pairs, PROMPT, _cfg(loss=loss, epochs=5))
        assert torch.isfinite(res.goal).all() and len(res.history) == 6


def test_offline_entry_point_with_hand_labelled_pairs(rollouts, tmp_path: Path) -> None:
    wins = [t for t in rollouts if t.success][:15]
    losses = [t for t in rollouts if not t.success][:15]
    labels = tmp_path / "labels.jsonl"
    labels.write_text(
        "".join(
            json.dumps({"chosen": w.id, "rejected": lo.id}) + "\n" for w, lo in zip(wins, losses, strict=True)
        )
    )
    pairs = load_labelled_pairs(labels, [t.id for t in rollouts])
    res = tune_offline(ToyAdapter(), rollouts, pairs, PROMPT, {"epochs": 20})
    assert res.n_train_pairs + res.n_heldout_pairs == 15
    assert float(res.goal[0] - res.goal[1]) > float(PROMPT[0] - PROMPT[1])


def _small(**kw) -> TuneConfig:
    base = {
        "iterations": 2,
        "stop_rule": "fixed",
        "start_from": "prompt",
        "rollouts": 120,
        "pairs": 30,
        "epochs": 15,
        "eval_episodes": 100,
        "preflight_episodes": 50,
        "envs": 16,
    }
    return TuneConfig.resolve(ToyAdapter(), overrides={**base, **kw})


def test_iterations_store_lineage_metrics_and_provenance(tmp_path: Path) -> None:
    bank = GoalBank(tmp_path / "bank")
    spec = load_task("toy_right")
    report = tune(spec, ToyAdapter(), bank, _small(length_normalize=True), tag="prod", log=lambda m: None)
    metas = [i.meta for i in bank.infos("toy_right")]
    accepted = [it for it in report.iterations if it["version"] is not None]
    assert accepted and len(metas) == 1 + len(accepted)  # unchanged or rejected iterations store nothing
    assert [(m.version, m.parent, m.method) for m in metas] == [
        (1, None, "prompt"),
        *((v, v - 1, "pgt-dpo") for v in range(2, len(metas) + 1)),
    ]
    m = metas[-1]
    assert m.provenance["validation"]["episodes"] == 200 and not m.provenance["validation"]["rejected"]
    assert set(m.metrics) == {"id", "ood"} and m.metrics["id"]["n"] == 100 and m.metrics["id"]["seed_set"]
    assert m.config["loss"]["beta"] == 0.6 and m.config["likelihood"] == "exact"
    assert m.provenance["n_rollouts"] == 120 and Path(m.provenance["rollout_dir"]).is_dir()
    assert m.config["task_spec"]["name"] == "toy_right" and m.metrics["id"]["episodes"].count("1") > 0
    n_ok = m.provenance["n_success"]
    assert m.provenance["pairs"] == min(30, n_ok, 120 - n_ok) and m.provenance["optimize"]["best_epoch"] >= 0
    assert report.prompt_version == 1 and report.preflight["goal_matters"]
    rows = report.comparison("id")
    assert rows[-1]["diff"].lo > 0  # PGT beats the prompt on paired seeds, beyond the CI
    assert report.tagged and bank.resolve("toy_right@prod")[1] in (2, 3)


def test_validation_gate_rejects_a_regressing_iteration(tmp_path: Path) -> None:
    """Summed log-probs with long failures (slips) vs short successes: iteration 2's DPO step
    pushes the goal the wrong way (pitfall 3). The gate, on validation seeds, refuses it."""
    bank = GoalBank(tmp_path / "bank")
    report = tune(load_task("toy_right"), ToyAdapter(), bank, _small(iterations=3), log=lambda m: None)
    rejected = [it for it in report.iterations if it["outcome"] == "rejected"]
    assert rejected, "this configuration is known to produce a regressing iteration"
    for it in rejected:
        g = it["gate"]
        assert it["version"] is None and g["diff"]["hi"] < 0 and g["candidate"] < g["reference"]
    versions = bank.infos("toy_right")
    assert len(versions) == 1 + len(report.iterations) - len(rejected)
    assert all(v.meta.parent == v.version - 1 for v in versions[1:])
    assert any("rejected" in n for n in report.notes)


def test_resume_does_not_redo_finished_iterations(tmp_path: Path) -> None:
    bank = GoalBank(tmp_path / "bank")
    spec = load_task("toy_right")
    r1 = tune(spec, ToyAdapter(), bank, _small(length_normalize=True), log=lambda m: None)
    run = Path(r1.run_dir)
    (run / "iter-2" / "result.json").unlink()  # as if interrupted during iteration 2
    ep = next((run / "iter-1" / "rollouts" / "episodes").iterdir())
    stamp = ep.stat().st_mtime_ns
    r2 = tune(spec, ToyAdapter(), bank, _small(length_normalize=True), log=lambda m: None)
    assert r2.run_dir == r1.run_dir and ep.stat().st_mtime_ns == stamp
    assert r2.iterations[0]["version"] == r1.iterations[0]["version"]  # iteration 1 was not redone
    before = [i.version for i in bank.infos("toy_right")]
    again = r1.iterations[1]["version"]
    if again is None:  # iteration 2 changed nothing the first time; re-running it changes nothing again
        assert r2.iterations[1]["version"] is None and len(before) == 2  # the prompt and iteration 1
    else:  # re-running iteration 2 stores its (identical) goal again, after iteration 1's version
        new = r2.iterations[1]["version"]
        assert (
            new == max(before) and bank.info(f"toy_right:v{new}").meta.parent == r1.iterations[0]["version"]
        )
        assert torch.equal(bank.get(f"toy_right:v{new}").goal, bank.get(f"toy_right:v{again}").goal)


def test_no_signal_fails_clearly_and_changes_nothing(tmp_path: Path) -> None:
    text = load_task("toy_right").path
    p = tmp_path / "toy_hopeless.toml"
    p.write_text(
        Path(text)
        .read_text()
        .replace('name = "toy_right"', 'name = "toy_hopeless"')
        .replace("max_steps = 20", "max_steps = 2")
    )
    spec = load_task_file(p)
    bank = GoalBank(tmp_path / "bank")
    bank.init()
    before = bank_state(bank.root / "tasks") if (bank.root / "tasks").exists() else {}
    with pytest.raises(NoPreferenceSignalError, match="0 successes out of 120 rollouts") as e:
        tune(spec, ToyAdapter(), bank, _small(preflight_episodes=0), log=lambda m: None)
    assert "must succeed sometimes" in e.value.hint and "initial prompt" in e.value.hint
    assert not (bank.root / "tasks").exists() or bank_state(bank.root / "tasks") == before
