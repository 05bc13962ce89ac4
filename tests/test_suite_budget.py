"""The suite's own guards (tests/conftest.py): the per-test budget report and the hard cap,
run on a tiny suite in a fresh pytest process, with and without xdist."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SUITE = '''
import time
import pytest

def test_quick():
    pass

def test_over_its_budget():
    time.sleep(1.5)

@pytest.mark.slow(reason="it has to")
def test_over_with_a_reason():
    time.sleep(1.5)

@pytest.mark.timeout(1)
def test_past_the_hard_cap():
    time.sleep(30)
'''

CONFTEST = f'''
import sys
sys.path.insert(0, {str(ROOT)!r})
from tests.conftest import TestBudget

def pytest_configure(config):
    config.addinivalue_line("markers", "slow(reason): long")
    config.pluginmanager.register(TestBudget(budget_s=1.0), "budget")
'''


@pytest.mark.parametrize("workers", ["0", "2"])
def test_the_summary_names_a_test_over_budget_without_a_reason_and_the_cap_fails_a_hung_one(
        tmp_path: Path, workers: str) -> None:
    (tmp_path / "test_tiny.py").write_text(SUITE)
    (tmp_path / "conftest.py").write_text(CONFTEST)
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-n", workers, "-q",
                        "--rootdir", str(tmp_path), "-c", "/dev/null", str(tmp_path)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=300)
    out = r.stdout
    assert r.returncode == 1 and "1 failed, 3 passed" in out, out[-3000:]
    assert "Timeout" in out and "test_past_the_hard_cap" in out  # the cap fails it, with its stack
    listed = out[out.index("over the 1 s budget, no reason given"):]
    assert "test_over_its_budget" in listed
    assert "test_over_with_a_reason" not in listed and "test_quick" not in listed
