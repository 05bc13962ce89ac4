"""Many writers at once, SIGKILL at any instant, waiting and stale locks.

Two halves. The contract tests (`backend_bank`) race threads against one bank and run once
per storage backend. The rest are local-only by nature: they need real processes and real
`flock`s, and a memory bank lives in one process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from goalbank.bank.store import GoalBank
from goalbank.errors import ConflictError, IncompatibleGoalError, LockTimeoutError
from tests.bank_writer import kill_after_lines, spawn_writer
from tests.conftest import put_goal

pytestmark = pytest.mark.processes  # racing writers, SIGKILLs and lock-wait bounds


# ---------------------------------------------------------------- contract: every backend, threads
def _run_threads(target, n: int) -> list[BaseException]:
    errors: list[BaseException] = []

    def run(k: int) -> None:
        try:
            target(k)
        except BaseException as e:  # reported by the test, not lost in the thread
            errors.append(e)

    threads = [threading.Thread(target=run, args=(k,), name=f"w{k}") for k in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not any(t.is_alive() for t in threads), "a writer thread hung"
    return errors


def test_concurrent_puts_from_many_threads_all_land_with_distinct_versions(backend_bank: GoalBank) -> None:
    def write(k: int) -> None:
        bank = GoalBank(storage=backend_bank.storage, lock_timeout=60)  # one handle per writer
        for i in range(6):
            rec = bank.put(
                "obsidian",
                torch.full((1000,), float(i)),
                prompt="p",
                adapter="a",
                policy_fingerprint="fp",
                provenance={"writer": f"w{k}", "i": i},
            )
            assert rec.goal.shape == (1000,)
            if i % 3 == 0:
                bank.tag(rec.ref, "prod")

    assert _run_threads(write, 4) == []
    bank = backend_bank
    assert bank.versions("obsidian") == list(range(1, 25))
    writers: dict[str, list[int]] = {}
    for info in bank.infos("obsidian"):
        writers.setdefault(info.meta.provenance["writer"], []).append(info.meta.provenance["i"])
    assert {w: sorted(i) for w, i in writers.items()} == {f"w{k}": list(range(6)) for k in range(4)}
    report = bank.verify()
    assert report.ok, report.problems
    assert [e.seq for e in bank.events("obsidian")] == list(range(1, 9))


def test_racing_compare_and_swap_has_exactly_one_winner(backend_bank: GoalBank) -> None:
    for i in range(4):
        put_goal(backend_bank, seed=i)
    start = threading.Barrier(4)

    def claim(k: int) -> None:
        start.wait()
        backend_bank.tag(f"obsidian:v{k + 1}", "prod", expected=None)

    errors = _run_threads(claim, 4)
    assert len(errors) == 3 and all(isinstance(e, ConflictError) for e in errors), errors
    (event,) = backend_bank.events("obsidian")
    assert event.old is None and backend_bank.aliases("obsidian") == {"prod": event.new}


def _hold_lock(bank: GoalBank, seconds: float) -> tuple[threading.Thread, threading.Event]:
    """Another writer (a thread) takes the task's lock and keeps it for `seconds`."""
    locked = threading.Event()

    def hold() -> None:
        with bank.task_lock("obsidian"):
            locked.set()
            time.sleep(seconds)

    t = threading.Thread(target=hold, name="holder", daemon=True)
    t.start()
    assert locked.wait(10)
    return t, locked


def test_lock_waits_then_times_out_naming_the_holder(backend_bank: GoalBank) -> None:
    if not backend_bank.storage.exclusive_locks:
        pytest.skip("an object store has no locks (tests/test_bank_s3.py races its writers instead)")
    put_goal(backend_bank)
    holder, _ = _hold_lock(backend_bank, 2.0)
    slow = GoalBank(storage=backend_bank.storage, lock_timeout=0.5)
    t0 = time.monotonic()
    with pytest.raises(LockTimeoutError, match="timed out after 0s waiting for the lock") as e:
        put_goal(slow, seed=1)
    assert time.monotonic() - t0 >= 0.5
    assert f"pid {os.getpid()}" in e.value.message and "GOALBANK_LOCK_TIMEOUT" in e.value.hint
    assert slow.versions("obsidian") == [1]
    holder.join()


def test_a_writer_waiting_on_a_thread_proceeds_when_it_releases(backend_bank: GoalBank) -> None:
    if not backend_bank.storage.exclusive_locks:
        pytest.skip("an object store has no locks (tests/test_bank_s3.py races its writers instead)")
    put_goal(backend_bank)
    holder, _ = _hold_lock(backend_bank, 0.7)
    t0 = time.monotonic()
    put_goal(GoalBank(storage=backend_bank.storage, lock_timeout=10), seed=1)
    assert 0.3 < time.monotonic() - t0 < 5
    assert backend_bank.versions("obsidian") == [1, 2]
    holder.join()


def test_a_failed_write_releases_the_lock(backend_bank: GoalBank) -> None:
    if not backend_bank.storage.exclusive_locks:
        pytest.skip("an object store has no locks (tests/test_bank_s3.py races its writers instead)")
    put_goal(backend_bank)
    with pytest.raises(IncompatibleGoalError):  # refused while holding the task's lock
        put_goal(backend_bank, dim=7)
    impatient = GoalBank(storage=backend_bank.storage, lock_timeout=0)
    put_goal(impatient, seed=1)  # would time out at once if the lock had leaked
    assert impatient.versions("obsidian") == [1, 2]


# ---------------------------------------------------------------- local only: processes and flock


def test_concurrent_puts_from_many_processes_all_land_with_distinct_versions(tmp_path: Path) -> None:
    root = tmp_path / "bank"
    procs = [spawn_writer(root, "obsidian", 8, 200_000, tag_every=3, name=f"w{k}") for k in range(4)]
    reads = 0
    reader = GoalBank(root)
    while any(p.poll() is None for p in procs):  # readers never see a torn file, and need no lock
        if reader.has_task("obsidian"):
            assert reader.get("obsidian").goal.shape == (200_000,)
            reads += 1
    outs = [p.communicate(timeout=240) for p in procs]
    assert reads > 0
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    reported = sorted(int(x) for out, _ in outs for x in out.split() if x.isdigit())
    bank = GoalBank(root)
    assert reported == list(range(1, 33)) == bank.versions("obsidian")
    writers = {}
    for v in bank.versions("obsidian"):
        prov = bank.info(f"obsidian:v{v}").meta.provenance
        writers.setdefault(prov["writer"], []).append(prov["i"])
    assert {w: sorted(i) for w, i in writers.items()} == {f"w{k}": list(range(8)) for k in range(4)}
    report = bank.verify()
    assert report.ok, report.problems
    assert [e.seq for e in bank.events("obsidian")] == list(range(1, 13))


def test_sigkill_at_any_instant_leaves_a_bank_that_verifies(tmp_path: Path) -> None:
    root = tmp_path / "bank"
    seen = 0
    for k in range(8):
        p = spawn_writer(root, "big", -1, 1_000_000, tag_every=2)  # 4 MB per version: kills land mid-write
        # lines "1", "t1", "2", "3", "t3", ...: after a version line the kill lands in its tag or
        # the next put, after a tag line in the next put
        reported = kill_after_lines(p, 1 + k % 3)
        bank = GoalBank(root)
        report = bank.verify()
        assert report.ok, report.problems
        versions = bank.versions("big")
        assert versions == list(range(1, len(versions) + 1))
        assert versions[-1] >= reported  # what a writer reported stored survives its death
        for v in versions[-2:]:
            assert bank.get(f"big:v{v}").goal.shape == (1_000_000,)
        seen = len(versions)
    assert seen >= 8  # every round stored at least the version it reported


def test_lock_waits_then_times_out_with_a_clear_message(bank: GoalBank) -> None:
    put_goal(bank)
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl,os,sys,time; fd=os.open(sys.argv[1], os.O_RDWR); "
            "fcntl.flock(fd, fcntl.LOCK_EX); print('locked', flush=True); time.sleep(60)",
            str(bank.root / "tasks" / "obsidian" / ".lock"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        slow = GoalBank(bank.root, lock_timeout=0.5)
        t0 = time.monotonic()
        with pytest.raises(LockTimeoutError, match="timed out after 0s waiting for the lock") as e:
            put_goal(slow, seed=1)
        assert time.monotonic() - t0 >= 0.5
        assert "GOALBANK_LOCK_TIMEOUT" in e.value.hint
        assert slow.versions("obsidian") == [1]
    finally:
        holder.kill()
        holder.wait()


def test_lock_of_a_killed_process_is_recovered(bank: GoalBank) -> None:
    put_goal(bank)
    lock = bank.root / "tasks" / "obsidian" / ".lock"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl,os,sys,time; fd=os.open(sys.argv[1], os.O_RDWR); "
            "fcntl.flock(fd, fcntl.LOCK_EX); os.pwrite(fd, b'{\"pid\": %d}' % os.getpid(), 0); "
            "print('locked', flush=True); time.sleep(60)",
            str(lock),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "locked"
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    assert lock.exists()  # the dead holder left its lock file behind ...
    t0 = time.monotonic()
    put_goal(GoalBank(bank.root, lock_timeout=5), seed=1)  # ... and it does not block anyone
    assert time.monotonic() - t0 < 2
    assert bank.versions("obsidian") == [1, 2]


def test_a_waiting_writer_proceeds_when_the_lock_is_released(bank: GoalBank) -> None:
    put_goal(bank)
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl,os,sys,time; fd=os.open(sys.argv[1], os.O_RDWR); "
            "fcntl.flock(fd, fcntl.LOCK_EX); print('locked', flush=True); time.sleep(0.7)",
            str(bank.root / "tasks" / "obsidian" / ".lock"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "locked"
    t0 = time.monotonic()
    put_goal(GoalBank(bank.root, lock_timeout=10), seed=1)
    assert 0.3 < time.monotonic() - t0 < 5
    holder.wait()
