"""The labelling page's server, label log, pair choice and ratings (issue 18), without a browser
(tests/test_label_page.py drives the page in chromium)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from goalbank.errors import GoalbankError
from goalbank.labelling.choice import next_comparison, next_pair
from goalbank.labelling.ratings import rate
from goalbank.labelling.store import LabelStore
from goalbank.pairs import load_labelled_pairs

pytest.importorskip("starlette")
TASK = "goto_yellow_ball_clear_of_walls"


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
    for _ in range(6):
        store.add("ana", "a", "b", "left", "tune")
        store.add("ana", "b", "c", "left", "tune")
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
