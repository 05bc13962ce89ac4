"""Shared fixtures: real banks in temporary directories, and a way to prove 'nothing changed'."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from goalbank.bank.store import GoalBank

# ---------------------------------------------------------------- running the suite in parallel
#: A test over this many seconds (setup and call, on an idle 2-core machine) must say why in its
#: `slow` marker: `@pytest.mark.slow(reason="...")`. The hard cap is pytest-timeout's `timeout`
#: in pyproject.toml, which fails the test that passes it, whatever the reason.
BUDGET_S = 60.0
#: Tests that must not share the machine with each other run on one xdist worker, one at a time
#: (`--dist loadgroup`): each marker here names its group.
GROUPED_MARKERS = ("browser", "processes")


def pytest_configure(config: pytest.Config) -> None:
    """Under xdist, each worker gets one torch thread: N workers x the default intra-op count
    would oversubscribe the cores (OpenMP threads spin), slowing every test. Subprocesses that
    a test starts inherit the same limit through OMP_NUM_THREADS."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        os.environ["OMP_NUM_THREADS"] = "1"
        torch.set_num_threads(1)
    config.pluginmanager.register(TestBudget(), "goalbank-test-budget")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        group = next((m for m in GROUPED_MARKERS if item.get_closest_marker(m) is not None), None)
        if group:
            item.add_marker(pytest.mark.xdist_group(group))


class TestBudget:
    """Sums each test's setup and call time (on the controller, from every xdist worker) and
    names, at the end, each test over the budget that gives no reason. A list, not a failure:
    the same test runs longer on a loaded machine, and a budget that failed then would be flaky."""

    __test__ = False  # not a test class

    def __init__(self, budget_s: float = BUDGET_S) -> None:
        self.budget_s = budget_s
        self.seconds: dict[str, float] = {}
        self.excused: set[str] = set()

    def pytest_collection_modifyitems(self, items: list[pytest.Item]) -> None:
        """A `slow(reason=...)` marker travels to the controller in the test's report."""
        for item in items:
            reason = next((m.kwargs["reason"] for m in item.iter_markers("slow") if m.kwargs.get("reason")), None)
            if reason:
                item.user_properties.append(("over_budget_because", reason))

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        if report.when in ("setup", "call"):
            self.seconds[report.nodeid] = self.seconds.get(report.nodeid, 0.0) + report.duration
        if any(k == "over_budget_because" for k, _ in report.user_properties):
            self.excused.add(report.nodeid)

    def pytest_terminal_summary(self, terminalreporter) -> None:
        over = sorted(((s, n) for n, s in self.seconds.items() if s > self.budget_s and n not in self.excused),
                      reverse=True)
        if over:
            terminalreporter.section(f"over the {self.budget_s:g} s budget, no reason given (tests/conftest.py)")
            for seconds, nodeid in over:
                terminalreporter.line(f"{seconds:7.1f} s  {nodeid}")


def bank_state(root: Path) -> dict[str, str]:
    """Every state-bearing file and its hash (locks and staging are not state)."""
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            rel = p.relative_to(root).as_posix()
            if rel.startswith(".tmp/") or f == ".lock":
                continue
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture
def bank(tmp_path: Path) -> GoalBank:
    return GoalBank(tmp_path / "bank", lock_timeout=5)


def put_goal(bank: GoalBank, task: str = "obsidian", dim: int = 512, seed: int = 0, **kw) -> object:
    g = torch.Generator().manual_seed(seed)
    kw.setdefault("prompt", f"mine {task}")
    kw.setdefault("adapter", "steve1")
    kw.setdefault("policy_fingerprint", "sha256:policy-a")
    return bank.put(task, torch.randn(dim, generator=g), **kw)


def run_cli(*args: str, bank: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run the real `goalbank` command in a fresh process."""
    e = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1", **(env or {})}
    if bank is not None:
        e["GOALBANK_HOME"] = str(bank)
    return subprocess.run(
        [sys.executable, "-m", "goalbank.cli.app", *args], capture_output=True, text=True, env=e, timeout=300
    )


# ---------------------------------------------------------------- one bank suite, every backend
# The bank's tests are contract tests: through `backend_bank` / `make_backend_bank` they run
# once per storage backend, so anything GoalBank does behind the `Storage` seam's back fails
# on the memory backend. Tests that need real files or real processes stay local-only.
BACKENDS = ("local", "memory", "s3")


@pytest.fixture(scope="session")
def moto_server():
    """moto's standalone S3 server, started once for the session when a test needs it."""
    from tests.s3_support import MotoServer

    server = MotoServer().start()
    yield server
    server.stop()


@pytest.fixture
def s3_env(moto_server, monkeypatch: pytest.MonkeyPatch):
    """The standard AWS variables pointing at the moto server (subprocesses inherit them)."""
    for k, v in moto_server.env().items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("AWS_PROFILE", raising=False)
    return moto_server


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def make_backend_bank(backend: str, tmp_path: Path, request: pytest.FixtureRequest):
    """`make_backend_bank("src")`: a fresh, named bank on this test's backend (for s3, a new
    bucket on the moto server, with run folders in the test's temporary directory)."""
    from goalbank.bank.storage import MemoryStorage

    server = request.getfixturevalue("s3_env") if backend == "s3" else None

    def make(name: str = "bank", **kw) -> GoalBank:
        if backend == "memory":
            return GoalBank(storage=MemoryStorage(name), **kw)
        if backend == "s3":
            from goalbank.bank.storage.s3 import S3Storage

            url = f"s3://{server.new_bucket()}/{name}"
            return GoalBank(storage=S3Storage(url, scratch=tmp_path / f"{name}-runs"), **kw)
        return GoalBank(tmp_path / name, **kw)

    return make


@pytest.fixture
def backend_bank(make_backend_bank) -> GoalBank:
    return make_backend_bank("bank", lock_timeout=5)


def is_memory(bank: GoalBank) -> bool:
    from goalbank.bank.storage import MemoryStorage

    return isinstance(bank.storage, MemoryStorage)


def is_s3(bank: GoalBank) -> bool:
    from goalbank.bank.storage.s3 import S3Storage

    return isinstance(bank.storage, S3Storage)


def is_local(bank: GoalBank) -> bool:
    return bank.root is not None


def bank_snapshot(bank: GoalBank) -> dict[str, str]:
    """`bank_state` through whichever backend holds the bank: proves 'nothing changed'."""
    if is_memory(bank):
        return {k: hashlib.sha256(v).hexdigest() for k, v in bank.storage.snapshot().items()}
    if is_s3(bank):
        from tests.s3_support import s3_snapshot

        return {k: v for k, v in s3_snapshot(bank).items() if not k.startswith(".goalbank-probe/")}
    return bank_state(bank.root)


def rewrite_object(bank: GoalBank, key: str, edit) -> None:
    """Damage an object behind the bank's back: in place on disk, like a flipped bit or a
    hand edit; overwritten in memory. `edit` maps the old bytes to the new."""
    if is_memory(bank) or is_s3(bank):
        bank.storage.replace(key, edit(bank.storage.read(key)))
    else:
        p = Path(bank.storage.describe(key))
        p.write_bytes(edit(p.read_bytes()))


def delete_object(bank: GoalBank, key: str) -> None:
    """Lose an object behind the bank's back (the bank itself never deletes)."""
    if is_memory(bank):
        bank.storage.delete(key)
    elif is_s3(bank):
        bank.storage.client.delete_object(Bucket=bank.storage.bucket, Key=bank.storage._key(key))
    else:
        Path(bank.storage.describe(key)).unlink()
