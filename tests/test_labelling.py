"""The labelling page's server, label log, pair choice and ratings (issue 18), without a browser
(tests/test_label_page.py drives the page in chromium)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from goalbank.errors import GoalbankError
from goalbank.labelling.choice import next_comparison, next_pair
from goalbank.labelling.ratings import VERSION_TAU, decisive_counts, rate, rate_versions
from goalbank.labelling.store import Label, LabelStore
from goalbank.pairs import load_labelled_pairs

pytest.importorskip("starlette")
TASK = "clear_of_walls"


def test_labels_are_appended_fsynced_undone_and_survive_a_cut_write(tmp_path: Path) -> None:
    store = LabelStore(tmp_path / "labels.jsonl")
    a = store.add("ana", "train-1", "train-2", "left", "tune")
    store.add("bo", "train-3", "train-4", "right", "tune")
    store.add("ana", "train-5", "train-6", "equal", "tune")
    assert store.undo("ana").id != a.id  # the last of ana's
    assert [(lab.rater, lab.answer) for lab in store.labels()] == [("ana", "left"), ("bo", "right")]
    assert store.pairs() == [("train-1", "train-2"), ("train-4", "train-3")]
    with store.path.open("a") as f:  # a server killed in the middle of a write
        f.write('{"kind": "label", "id": "x", "ra')
    assert len(LabelStore(store.path).labels()) == 2
    store.add("ana", "train-7", "train-8", "left", "tune")  # the cut line is dropped, nothing else
    assert [lab.left for lab in store.labels()] == ["train-1", "train-3", "train-7"]
    assert all(json.loads(line) for line in store.path.read_text().splitlines())
    with pytest.raises(GoalbankError, match="not one of"):
        store.add("ana", "train-1", "train-2", "maybe", "tune")
    assert len(store.labels()) == 3
    # `goalbank tune --labels` reads the log itself
    pairs = load_labelled_pairs(store.path, [f"train-{i}" for i in range(1, 9)])
    assert (pairs.chosen, pairs.rejected) == ((0, 3, 6), (1, 2, 7))


def test_ratings_follow_the_judgements_and_choice_prefers_uncertain_pairs(tmp_path: Path) -> None:
    store = LabelStore(tmp_path / "l.jsonl")
    for i in range(6):  # six raters agree
        store.add(f"r{i}", "a", "b", "left", "tune")
        store.add(f"r{i}", "b", "c", "left", "tune")
    r = rate(store.labels())
    assert r["a"].mu > r["b"].mu > r["c"].mu and r["a"].sigma < 25 / 3
    # with a and c well separated, the next pair is never the settled (a, c) while a new item waits
    items = ["a", "b", "c", "d"]
    pair = next_pair(items, store.labels(), "bo")
    assert pair is not None and "d" in pair
    fixed = [("A1", "B1"), ("A2", "B2")]
    seen = {frozenset(next_comparison(fixed, [], f"r{i}")) for i in range(10)}
    assert seen == {frozenset(p) for p in fixed}
    sides = {next_comparison(fixed, [], f"r{i}")[0][0] for i in range(20)}
    assert sides == {"A", "B"}  # blind: either version may be on the left


def test_version_ratings_grow_surer_with_comparisons_and_the_sign_test_counts_decisive_ones(tmp_path: Path) -> None:
    """Frozen versions are rated without openskill's dynamics term: sigma keeps falling with more
    comparisons, where the labelling default settles near 1.2; draws and skips are no wins."""
    store = LabelStore(tmp_path / "l.jsonl")
    answers = ["left", "left", "right", "equal", "skip"]
    for i in range(400):
        store.add(f"r{i}", f"a{i}", f"b{i}", answers[i % 5], "compare")
    key = {**{f"a{i}": "v2" for i in range(400)}, **{f"b{i}": "v1" for i in range(400)}}
    frozen, drifting = rate(store.labels(), key, tau=VERSION_TAU), rate(store.labels(), key)
    assert frozen["v2"].games == 320 and frozen["v2"].mu > frozen["v1"].mu
    assert frozen["v2"].sigma < 0.95 < 1.1 < drifting["v2"].sigma
    counts = decisive_counts(store.labels(), key)
    assert counts.wins == {"v2": 160, "v1": 80} and counts.draws == 80
    expected = 2 * sum(math.comb(240, i) for i in range(81)) / 2**240
    assert counts.p_value() == pytest.approx(expected, rel=1e-9)
    assert decisive_counts([], key).p_value() == 1.0


def test_version_ratings_do_not_depend_on_the_order_of_the_answers(tmp_path: Path) -> None:
    """One online pass does (the same answers, reversed, move mu); the mean over shuffles of the
    canonically ordered answers is the same for any arrival order."""
    forward, backward = LabelStore(tmp_path / "f.jsonl"), LabelStore(tmp_path / "b.jsonl")
    answers = ["left"] * 30 + ["right"] * 10 + ["equal"] * 8
    for i, a in enumerate(answers):
        forward.add(f"r{i}", f"a{i}", f"b{i}", a, "compare")
    for i, a in reversed(list(enumerate(answers))):
        backward.add(f"r{i}", f"a{i}", f"b{i}", a, "compare")
    key = {**{f"a{i}": "v2" for i in range(48)}, **{f"b{i}": "v1" for i in range(48)}}
    one_pass = [rate(s.labels(), key, tau=VERSION_TAU)["v2"].mu for s in (forward, backward)]
    assert abs(one_pass[0] - one_pass[1]) > 0.1
    averaged = [rate_versions(s.labels(), key) for s in (forward, backward)]
    assert averaged[0] == averaged[1] and averaged[0]["v2"].mu > averaged[0]["v1"].mu
    assert min(one_pass) < averaged[0]["v2"].mu < max(one_pass)


def test_version_ratings_are_order_free_for_answers_alike_but_for_their_answer() -> None:
    """A store lets a rater judge a pair once, but `rate_versions` takes any labels (a merged
    export, a script's): answers alike but for their answer used to keep their arrival order."""
    answers = ["left"] * 12 + ["right"] * 5 + ["equal"] * 3
    labels = [Label(str(i), "bo", float(i), "a0", "b0", a, "compare") for i, a in enumerate(answers)]
    key = {"a0": "v2", "b0": "v1"}
    assert rate_versions(labels, key) == rate_versions(labels[::-1], key)


def test_balanced_rule_judges_every_rollout_about_equally_and_never_repeats_a_pair(tmp_path: Path) -> None:
    store = LabelStore(tmp_path / "l.jsonl")
    items = [f"train-{i}" for i in range(8)]
    shown = []
    for _ in range(28):  # every pair of 8 rollouts, once
        pair = next_pair(items, store.labels(), "bo", rule="balanced")
        assert pair is not None
        shown.append(frozenset(pair))
        store.add("bo", *pair, "left", "tune")
        counts = [sum(i in p for p in shown) for i in items]
        assert max(counts) - min(counts) <= 2  # no rollout falls behind while others are judged
    assert len(set(shown)) == 28
    assert next_pair(items, store.labels(), "bo", rule="balanced") is None
    # a second rater starts afresh, in an order of its own
    assert next_pair(items, store.labels(), "al", rule="balanced") is not None


def test_label_refuses_an_unknown_pair_rule(tmp_path: Path) -> None:
    from .conftest import run_cli

    r = run_cli("label", str(tmp_path), "--pairs", "closest", bank=tmp_path / "bank")
    assert r.returncode != 0 and "unknown pair rule 'closest'" in r.stderr and "--pairs uncertain" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "bank").exists()


@pytest.fixture(scope="module")
def labelled_run(tmp_path_factory) -> Path:
    """A people-ranked BabyAI task's first round: rollouts waiting for labels."""
    pytest.importorskip("minigrid")
    root = tmp_path_factory.mktemp("label")
    env = {**os.environ, "GOALBANK_HOME": str(root / "bank"), "COLUMNS": "200"}
    r = subprocess.run([sys.executable, "-m", "goalbank.cli.app", "tune", TASK, "--rollouts", "12"],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 2 and "goalbank label" in r.stderr, r.stderr[-2000:]
    (run,) = (root / "bank" / "runs" / TASK).glob("labelled-*")
    return run


@pytest.fixture
def client(labelled_run: Path, tmp_path: Path):
    from starlette.testclient import TestClient

    from goalbank.labelling.app import create_app
    from goalbank.labelling.session import session_for_run

    session = session_for_run(labelled_run)
    session.store = LabelStore(tmp_path / "labels.jsonl")
    return TestClient(create_app(session), base_url="http://127.0.0.1:8765"), session


def test_the_page_and_frames_need_the_token(client) -> None:
    c, s = client
    assert c.get("/").status_code == 403
    page = c.get(f"/?token={s.token}")
    assert page.status_code == 200 and "Which episode" in page.text
    assert "http" not in page.text.split("<body>")[1].replace("http://", "")  # no CDN: nothing loaded from afar
    item = next(iter(s.items.values()))
    assert item.frames >= 2
    assert c.get(f"/frames/{item.id}/0.png").status_code == 403
    png = c.get(f"/frames/{item.id}/0.png?token={s.token}")
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    assert c.get(f"/frames/{item.id}/{item.frames}.png?token={s.token}").status_code == 404
    for bad in ("..%2F..%2Ftask.json", "..", "%2Fetc%2Fpasswd"):
        assert c.get(f"/frames/{bad}/0.png?token={s.token}").status_code == 404


def test_answers_are_checked_and_cross_site_posts_refused(client) -> None:
    c, s = client
    h = {"X-Goalbank-Token": s.token}
    nxt = c.get("/api/next?rater=ana", headers=h).json()
    body = {"rater": "ana", "left": nxt["left"]["id"], "right": nxt["right"]["id"], "answer": "left"}
    assert c.post("/api/label", json=body).status_code == 403  # no token header
    assert c.post("/api/label", data=body, headers=h).status_code == 415  # a form post
    cross = {**h, "Origin": "http://evil.example"}
    assert c.post("/api/label", json=body, headers=cross).status_code == 403
    for broken in ({**body, "answer": "maybe"}, {**body, "left": "../../etc"}, {**body, "rater": " "},
                   {**body, "right": body["left"]}):
        r = c.post("/api/label", json=broken, headers=h)
        assert r.status_code == 400 and r.json()["error"]
    assert s.store.labels() == []  # nothing written by any of them
    assert c.post("/api/label", json=body, headers=h).json()["ok"]
    assert c.post("/api/undo", json={"rater": "ana"}, headers=h).json()["undone"]["answer"] == "left"
    assert c.post("/api/undo", json={"rater": "ana"}, headers=h).json()["undone"] is None
    assert s.store.labels() == []


def test_a_run_with_camera_frames_is_shown_as_recorded_without_loading_the_policy(tmp_path: Path, monkeypatch) -> None:
    """explore_climb's rounds (Minecraft frames) go through the same page: the recorded frames are
    shown as they are, and the policy is never built to replay them."""
    import numpy as np
    import torch
    from PIL import Image

    from goalbank.labelling.session import session_for_run
    from goalbank.protocol import Trajectory
    from goalbank.records import RolloutSet
    from goalbank.registry import Family
    from goalbank.tasks import load_task

    spec = load_task("explore_climb")
    run = tmp_path / "labelled-x"
    out = RolloutSet(run / "rollouts")
    out.open({"task": spec.name, "split": "train", "adapter": "groot", "adapter_options": {}}, torch.zeros(4))
    rng = np.random.default_rng(0)
    for seed in (1, 2):
        frames = rng.integers(0, 255, (5, 64, 64, 3), dtype=np.uint8)
        out.write(Trajectory(id=f"train-{seed}", obs={"image": frames}, actions={"a": np.zeros((5, 1))},
                             rewards=np.zeros(5, np.float32), success=False, seed=seed, scenario="train",
                             goal_ref="g"))
    (run / "task.json").write_text(json.dumps(spec.to_dict()))
    monkeypatch.setattr(Family, "build_adapter", lambda *a, **k: pytest.fail("the policy was loaded"))
    session = session_for_run(run)
    assert sorted(session.items) == ["train-1", "train-2"] and session.items["train-1"].frames == 5
    shown = np.asarray(Image.open(session.items["train-2"].frames_dir / "0004.png"))
    assert np.array_equal(shown, frames[4])


def test_a_blind_comparison_rates_versions_in_the_bank_and_eval_reports_it(tmp_path: Path) -> None:
    """Two versions on the same seeds, items opaque, sides shuffled; the ratings go to the bank
    beside the versions; `eval`, `list` and `show` report them; `verify` accepts the folder."""
    pytest.importorskip("minigrid")
    import goalbank.adapters
    from starlette.testclient import TestClient

    from goalbank.bank.ratings import human_ratings
    from goalbank.bank.store import GoalBank
    from goalbank.labelling.app import create_app
    from goalbank.labelling.compare import collect_versions, compare_session, store_ratings
    from goalbank.tasks import load_task

    from .conftest import run_cli

    spec, adapter = load_task(TASK), goalbank.adapters.load("babyai")
    bank = GoalBank(tmp_path / "bank")
    for method, text in (("prompt", spec.prompt["text"]), ("hand", spec.canonical_prompt)):
        bank.put(TASK, adapter.initial_goal({"kind": "text", "text": text}), prompt=spec.prompt, adapter="babyai",
                 policy_fingerprint=adapter.fingerprint, method=method,
                 config={"task_spec": spec.to_dict(), "adapter_options": {}})
    folder = tmp_path / "compare"
    body = collect_versions(bank, [f"{TASK}:v1", f"{TASK}:v2"], "id", 6, folder)
    assert len(body["items"]) == 12 and all(len(i) == 16 for i in body["items"])  # opaque ids
    session = compare_session(folder, body)
    c = TestClient(create_app(session), base_url="http://127.0.0.1:8765")
    h = {"X-Goalbank-Token": session.token}
    version = {i: v["ref"] for i, v in body["items"].items()}
    lefts = set()
    while not (nxt := c.get("/api/next?rater=ana", headers=h).json()).get("finished"):
        left, right = nxt["left"]["id"], nxt["right"]["id"]
        lefts.add(version[left])
        answer = "left" if version[left].endswith(":v2") else "right"  # this rater always prefers v2
        assert c.post("/api/label", json={"rater": "ana", "left": left, "right": right, "answer": answer},
                      headers=h).json()["ok"]
    assert lefts == {f"{TASK}:v1", f"{TASK}:v2"}  # either version may sit on the left
    # a pair the comparison does not show is refused: same version twice, or two seeds
    same = [i for i, v in body["items"].items() if v["ref"].endswith(":v1")][:2]
    assert c.post("/api/label", json={"rater": "ana", "left": same[0], "right": same[1], "answer": "left"},
                  headers=h).status_code == 400
    result = store_ratings(bank, folder)
    assert result["labels"] == 6 and result["ratings"][2]["mu"] > result["ratings"][1]["mu"]
    assert result["decisive"] == {"wins": {"v1": 0, "v2": 6}, "draws": 0, "sign_test_p": 2 / 2**6}
    assert store_ratings(bank, folder)["session"] == result["session"]  # stored once
    rated = human_ratings(bank, TASK)
    assert set(rated) == {1, 2} and rated[2]["against"] == ["v1"]
    r = run_cli("eval", TASK, "--json", bank=bank.root)
    (people,) = json.loads(r.stdout)["people_ranked"]
    assert people["ref"] == f"{TASK}:v2" and people["against"][f"{TASK}:v1"]["verdict"] in ("better", "no clear difference")
    assert people["against"][f"{TASK}:v1"]["decisive"] == {"won": 6, "lost": 0, "draws": 0, "sign_test_p": 2 / 2**6}
    assert r.returncode == 0
    table = run_cli("eval", TASK, bank=bank.root)  # the table, as a person reads it
    assert table.returncode == 0 and "people-ranked" in table.stdout and "Traceback" not in table.stderr
    assert "6/0 (0.031)" in table.stdout
    shown = run_cli("show", f"{TASK}:v2", "--json", bank=bank.root)
    assert json.loads(shown.stdout)["human"]["mu"] == pytest.approx(rated[2]["mu"])
    assert "(people)" in run_cli("list", TASK, bank=bank.root).stdout
    assert run_cli("verify", bank=bank.root).returncode == 0


def test_a_pair_is_judged_once_per_rater(tmp_path: Path) -> None:
    store = LabelStore(tmp_path / "l.jsonl")
    store.add("ana", "a", "b", "left", "tune")
    with pytest.raises(GoalbankError, match="judged this pair already"):
        store.add("ana", "b", "a", "right", "tune")  # the same pair, sides swapped (a second tab)
    store.add("bo", "a", "b", "right", "tune")  # another rater may
    store.undo("ana")
    store.add("ana", "a", "b", "equal", "tune")  # after an undo, again
    assert [(lab.rater, lab.answer) for lab in store.labels()] == [("bo", "right"), ("ana", "equal")]


def test_labelled_select_is_validated() -> None:
    from goalbank.adapters.toy.adapter import ToyAdapter

    from goalbank.config import TuneConfig

    assert TuneConfig.resolve(ToyAdapter(), overrides={"labelled_select": "last"}).labelled_select == "last"
    with pytest.raises(GoalbankError, match="labelled_select"):
        TuneConfig.resolve(ToyAdapter(), overrides={"labelled_select": "best"})


def test_ranked_label_pairs_rate_the_rollouts_and_pair_best_with_worst(tmp_path: Path) -> None:
    """`labelled_pairs = "ranked"`: the answers rate each rollout; the best meets the worst."""
    import numpy as np

    from goalbank.config import TuneConfig
    from goalbank.protocol import Trajectory
    from goalbank.stages import RatedLabelPairs

    ids = ["a", "b", "c", "d", "e", "f"]
    order = ["a", "b", "c", "d", "e", "f"]  # the people's hidden ranking, best first
    lines = [{"chosen": x, "rejected": y} for i, x in enumerate(order) for y in order[i + 1:]]
    labels = tmp_path / "labels.jsonl"
    labels.write_text("".join(json.dumps(row) + "\n" for row in lines))
    trajs = [Trajectory(id=i, seed=k, obs={}, actions={}, rewards=np.zeros(1, np.float32), success=False,
                        scenario="t", goal_ref="prompt")
             for k, i in enumerate(ids)]
    pairs = RatedLabelPairs(labels, count=2).pairs(trajs, seed=0)
    assert pairs.mode == "people_ranked"
    assert [ids[c] for c in pairs.chosen] == ["a", "b"] and [ids[r] for r in pairs.rejected] == ["f", "e"]
    assert TuneConfig().labelled_pairs == "answers"
    with pytest.raises(GoalbankError, match="labelled_pairs"):
        TuneConfig.resolve(overrides={"labelled_pairs": "best"})
