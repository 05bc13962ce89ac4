"""The README's Python blocks marked "tested as written" run exactly as printed there."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
MARK = "<!-- doc: tested by tests/test_readme_python.py::test_the_episode_block_runs_as_written -->"


def marked_blocks() -> list[str]:
    text = README.read_text()
    blocks = re.findall(re.escape(MARK) + r"\n```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == text.count(MARK), "every marked block must be a python block right below its mark"
    return blocks


def test_the_episode_block_runs_as_written(tmp_path: Path) -> None:
    pytest.importorskip("minigrid")
    (block,) = [b for b in marked_blocks() if "run_episode" in b]
    import goalbank.adapters

    from goalbank.algorithm import tune
    from goalbank.bank.store import GoalBank
    from goalbank.config import TuneConfig
    from goalbank.tasks import load_task

    bank = tmp_path / "bank"  # `goalbank tune pickup_blue_box --tag prod`, at a tiny budget
    adapter = goalbank.adapters.load("babyai")
    small = {"iterations": 1, "stop_rule": "fixed", "start_from": "prompt", "rollouts": 64, "min_winners": 0,
             "epochs": 3, "max_epochs": 0, "eval_episodes": 20, "preflight_episodes": 0, "val_episodes": 20}
    spec = load_task("pickup_blue_box")
    tune(spec, adapter, GoalBank(bank), TuneConfig.resolve(adapter, spec.tuning, small), tag="prod",
         log=lambda m: None)
    env = {"GOALBANK_HOME": str(bank), "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, "-W", "default", "-c", block], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    version, success, length, *_ = r.stdout.split()
    assert int(version) >= 1 and success in ("True", "False") and 1 <= int(length) <= 64
    assert "pkg_resources" not in r.stderr  # the Python API is quiet
