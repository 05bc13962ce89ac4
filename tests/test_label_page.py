"""The labelling page in a real browser: Debian's chromium driven by Playwright (issue 18).

Labels pairs by keyboard and by click, undoes one, kills the server mid-session (SIGKILL),
restarts it and carries on, then checks the label log: every answer there, with who and what
was shown, the undone one withdrawn, nothing half-written.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from goalbank.labelling.store import LabelStore

pytestmark = pytest.mark.browser
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
TASK = "clear_of_walls"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    pytest.importorskip("minigrid")
    root = tmp_path_factory.mktemp("page")
    env = {**os.environ, "GOALBANK_HOME": str(root / "bank")}
    r = subprocess.run([sys.executable, "-m", "goalbank.cli.app", "tune", TASK, "--rollouts", "10"],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 2, r.stderr[-2000:]
    (run,) = (root / "bank" / "runs" / TASK).glob("labelled-*")
    return run


def start_server(run: Path, port: int) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "goalbank.cli.app", "label", str(run), "--port", str(port),
                             "--rater", "ana"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "COLUMNS": "400"})
    url = None
    deadline = time.time() + 120
    while time.time() < deadline and url is None:
        line = proc.stdout.readline()  # type: ignore[union-attr]
        found = re.search(r"open (http://\S+)", line)
        url = found.group(1) if found else None
        if proc.poll() is not None:
            raise AssertionError(proc.stderr.read())  # type: ignore[union-attr]
    assert url, "the server printed no address"
    while time.time() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return proc, url
        except OSError:
            time.sleep(0.2)
    raise AssertionError("the server never listened")


def answered(page, n: int) -> None:
    page.wait_for_function(f"document.body.dataset.done === '{n}'", timeout=20_000)


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install chromium; make test does, as root)")
def test_label_by_keyboard_and_click_survives_a_killed_server(run_dir: Path, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    port = free_port()
    server, url = start_server(run_dir, port)
    shown: list[tuple[str, str]] = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page()
            page.goto(url)
            answered(page, 0)
            page.wait_for_function("document.getElementById('left').complete")

            def pair() -> tuple[str, str]:
                return page.evaluate("[document.body.dataset.left, document.body.dataset.right]")

            shown.append(pair())
            page.keyboard.press("ArrowLeft")  # keyboard: left better
            answered(page, 1)
            shown.append(pair())
            page.click("#pick-right")  # click: right better
            answered(page, 2)
            shown.append(pair())
            page.keyboard.press("ArrowUp")  # equal
            answered(page, 3)
            page.keyboard.press("u")  # undo the equal
            answered(page, 2)
            page.screenshot(path=str(tmp_path / "page.png"))
            server.send_signal(signal.SIGKILL)  # mid-session
            server.wait(timeout=10)
            server, url2 = start_server(run_dir, port)
            assert url2.split("token=")[0] == url.split("token=")[0]
            page.goto(url2)  # a restart has a new token: the old page is refused, the new one resumes
            answered(page, 2)
            shown.append(pair())
            page.click("#pick-left")
            answered(page, 3)
            bad = page.evaluate("""async () => (await fetch('/api/label', {method: 'POST',
                headers: {'Content-Type': 'application/json', 'X-Goalbank-Token': 'wrong'},
                body: JSON.stringify({rater: 'ana', left: 'a', right: 'b', answer: 'left'})})).status""")
            assert bad == 403
            browser.close()
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=10)
    assert (tmp_path / "page.png").stat().st_size > 5000
    store = LabelStore(run_dir / "labels.jsonl")
    labels = store.labels()
    assert [(lab.left, lab.right, lab.answer) for lab in labels] == [
        (*shown[0], "left"), (*shown[1], "right"), (*shown[3], "left")]
    assert all(lab.rater == "ana" and lab.mode == "tune" and lab.at > 0 for lab in labels)
    kinds = [r["kind"] for r in store.rows()]
    assert kinds == ["label", "label", "label", "undo", "label"]


@pytest.mark.slow(reason="two label-and-tune rounds and a blind comparison, each a real CLI process and a "
                  "real page: about ten process starts, the smallest loop with a round from a tuned goal")
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (make test installs it)")
def test_two_balanced_rounds_through_the_page_store_a_goal_each_and_compare_every_seed_once(tmp_path: Path) -> None:
    """The whole people-ranked loop through the page, at the smallest size that still has a
    round starting from a tuned goal: label, tune, a second round from that goal, then a blind
    comparison of the last goal with the prompt, one torch thread (the script's default). Every
    round stores a goal from the one before, its labels are the ones tuned on, every compared
    seed is answered once and the decisive answers add up, and the ratings land in the bank.

    Which way the goal moves is a five-round property: benchmarks/people_ranked.py --rounds 5
    --episodes 400 (docs/labelling.md; results in benchmarks/results/people_ranked_5rounds_*.json,
    where the tuned goal won more decisive comparisons than it lost in all seven runs). At two
    rounds it went either way (15 won, 12 lost at 40 episodes; 28 won, 39 lost at 100:
    benchmarks/results/people_ranked_2rounds_balanced_{40,100}.json, run beside other work), so
    asserting a direction here would test a draw's luck."""
    import json

    out = tmp_path / "result.json"
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "benchmarks" / "people_ranked.py"), "--rounds", "2", "--rollouts",
                        "40", "--labels", "60", "--episodes", "40", "--seed", "0", "--pairs", "balanced",
                        "--out", str(out)], capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["threads"] == 1 and [row["version"] for row in result["rounds"]] == [2, 3]
    assert [row["from"] for row in result["rounds"]] == ["prompt", "clear_of_walls:v2"]
    assert result["tuning_labels"] == 2 * 60 and result["comparisons"] == 40
    assert result["versions"] == ["clear_of_walls:v1", "clear_of_walls:v3"]
    assert set(result["hidden_criterion"]) == {"judged", "clearance", "success"}
    (row,) = result["ratings"]["people_ranked"]
    (against,) = row["against"].values()
    assert against["games"] == 40
    d = against["decisive"]
    assert d["won"] + d["lost"] + d["draws"] == 40 and 0 <= d["sign_test_p"] <= 1, d
