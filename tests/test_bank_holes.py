"""Regression tests for the holes an adversarial pass found (issue 14), one section each.

Every test here failed before its fix. Contract tests take `backend_bank` and run on every
storage backend; the ones that need real files or processes are local-only.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from goalbank.bank.bundle import BUNDLE_FORMAT, MANIFEST, import_bundle, write_tar
from goalbank.bank.storage import MemoryStorage
from goalbank.bank.store import MARKER, GoalBank
from goalbank.errors import (
    ConflictError,
    CorruptFileError,
    GoalbankError,
    InvalidGoalError,
    InvalidRefError,
    NotFoundError,
)
from tests.conftest import put_goal, run_cli

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------- hole 1: concurrent init
class _RacingStorage(MemoryStorage):
    """A memory store where another creator publishes the marker right after our first check."""

    def __init__(self) -> None:
        super().__init__("racing")
        self.raced = False

    def exists(self, key: str) -> bool:
        found = super().exists(key)
        if key == MARKER and not found and not self.raced:
            self.raced = True
            self.create(MARKER, b'{"format": "goalbank.bank/1"}')  # the other process wins here
        return found


def test_init_survives_a_creator_publishing_the_marker_between_checks() -> None:
    storage = _RacingStorage()
    GoalBank(storage=storage).init()  # used to raise "exists, is not empty and is not a bank"
    assert storage.raced and GoalBank(storage=storage).exists()


def test_init_still_refuses_a_foreign_folder(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(GoalbankError, match="is not empty and is not a goalbank bank"):
        GoalBank(tmp_path).init()


# ---------------------------------------------------------------- hole 7: a typo is not an empty bank
def test_verify_of_a_missing_path_fails_clearly(tmp_path: Path) -> None:
    with pytest.raises(NotFoundError, match="no goalbank bank"):
        GoalBank(tmp_path / "no" / "such").verify()
    r = run_cli("verify", "--bank", str(tmp_path / "no" / "such"))
    assert r.returncode != 0 and "no goalbank bank" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "no").exists()  # reads create nothing


def test_list_of_a_foreign_folder_is_not_called_empty(tmp_path: Path) -> None:
    (tmp_path / "data.csv").write_text("1,2\n")
    r = run_cli("list", "--bank", str(tmp_path))
    assert r.returncode != 0 and "is not a goalbank bank" in r.stderr and "empty" not in r.stdout


def test_an_initialised_empty_bank_still_lists_as_empty(tmp_path: Path) -> None:
    GoalBank(tmp_path / "b").init()
    r = run_cli("list", "--bank", str(tmp_path / "b"))
    assert r.returncode == 0 and "empty" in r.stdout


def test_pre_tune_questions_on_a_bank_that_does_not_exist_yet(tmp_path: Path) -> None:
    """`goalbank tune` on a fresh GOALBANK_HOME asks these before the first write."""
    bank = GoalBank(tmp_path / "fresh")
    assert bank.has_task("obsidian") is False
    assert bank.compatibility_problems("obsidian", adapter="a", goal_shape=(4,), dtype="F32") == []
    assert bank.tasks() == []
    with pytest.raises(NotFoundError, match="no goalbank bank"):
        bank.get("obsidian")
    assert not (tmp_path / "fresh").exists()
    put_goal(bank)  # the first write creates it
    assert bank.exists() and bank.verify().ok


# ---------------------------------------------------------------- hole 5: clean errors
@pytest.mark.parametrize(
    "kw",
    [
        {"metrics": {"id": {"mean": 0.5, "n": 10, "ci": {"lo": float("nan")}}}},
        {"prompt": {"kind": "text", "text": "x", "weights": [1.0, float("inf")]}},
        {"metrics": {"id": {"mean": np.float32("nan"), "n": 10}}},
        {"provenance": {"obj": object()}},
    ],
)
def test_put_refuses_nested_nan_and_non_json_cleanly(backend_bank: GoalBank, kw: dict) -> None:
    with pytest.raises(InvalidGoalError, match=r"cannot be stored|is nan"):
        put_goal(backend_bank, **kw)
    assert not backend_bank.has_task("obsidian")


def test_numpy_scalars_in_metrics_are_stored_as_numbers(backend_bank: GoalBank) -> None:
    put_goal(
        backend_bank, metrics={"id": {"mean": np.float64(0.25), "n": np.int64(8), "lo": torch.tensor(0.1)}}
    )
    m = backend_bank.info("obsidian").meta.metrics["id"]
    assert (
        m["mean"] == 0.25 and m["n"] == 8 and type(m["n"]) is int and math.isclose(m["lo"], 0.1, rel_tol=1e-6)
    )


def test_a_failed_first_put_leaves_no_task_folder(tmp_path: Path) -> None:
    bank = GoalBank(tmp_path / "b")
    with pytest.raises(NotFoundError, match="parent version v3"):
        put_goal(bank, parent=3)
    assert not (tmp_path / "b" / "tasks" / "obsidian").exists()
    put_goal(bank, task="wood")
    with pytest.raises(GoalbankError):
        put_goal(bank, task="stone", adapter="")
    assert sorted(os.listdir(tmp_path / "b" / "tasks")) == ["wood"]


@pytest.mark.parametrize("ref", [123, None, 1.5, ["obsidian"]])
def test_get_of_a_non_string_ref_is_a_clean_error(backend_bank: GoalBank, ref: object) -> None:
    put_goal(backend_bank)
    with pytest.raises(InvalidRefError):
        backend_bank.get(ref)  # type: ignore[arg-type]


def test_tag_expected_accepts_vn_and_says_it_once(backend_bank: GoalBank) -> None:
    put_goal(backend_bank)
    put_goal(backend_bank, seed=1)
    backend_bank.tag("obsidian:v1", "prod", expected=None)
    backend_bank.tag("obsidian:v2", "prod", expected="v1")  # "v1" means version 1
    with pytest.raises(ConflictError) as e:
        backend_bank.tag("obsidian:v1", "prod", expected="v1")
    assert "not v1 as expected" in e.value.message and "vv1" not in e.value.message
    with pytest.raises(InvalidRefError):
        backend_bank.tag("obsidian:v1", "prod", expected="first")


def test_export_to_a_missing_folder_is_a_clean_cli_error(tmp_path: Path) -> None:
    bank = GoalBank(tmp_path / "b")
    put_goal(bank)
    r = run_cli("export", "obsidian", "-o", str(tmp_path / "missing" / "dir" / "x.bundle"), bank=bank.root)
    err = " ".join(r.stderr.split())  # rich wraps long lines
    assert r.returncode == 2 and "does not exist" in err and "Traceback" not in err


# ---------------------------------------------------------------- holes 2 and 3: bundles as a whole
def _tar(path: Path, members: list[tuple[str, bytes]]) -> Path:
    write_tar(path, members)
    return path


def _entry(task: str, version: int, member: str, raw: bytes) -> dict:
    return {"task": task, "version": version, "member": member, "sha256": hashlib.sha256(raw).hexdigest()}


def _manifest(*entries: dict) -> bytes:
    return json.dumps({"format": BUNDLE_FORMAT, "entries": list(entries)}).encode()


def _version_bytes(tmp_path: Path, name: str, task: str, n: int = 1, **kw) -> list[bytes]:
    bank = GoalBank(tmp_path / name)
    for i in range(n):
        put_goal(bank, task=task, seed=i, **kw)
    return [bank.storage.read(bank.version_key(task, v)) for v in bank.versions(task)]


def test_a_bundle_listing_one_version_twice_is_refused_before_any_write(tmp_path: Path) -> None:
    (a,) = _version_bytes(tmp_path, "a", "dup")
    (b,) = _version_bytes(tmp_path, "b", "dup", prompt="other")
    (n,) = _version_bytes(tmp_path, "n", "newt")
    bundle = _tar(
        tmp_path / "x.bundle",
        [
            (
                MANIFEST,
                _manifest(_entry("newt", 1, "n", n), _entry("dup", 1, "a", a), _entry("dup", 1, "b", b)),
            ),
            ("n", n),
            ("a", a),
            ("b", b),
        ],
    )
    dst = GoalBank(tmp_path / "dst")
    with pytest.raises(CorruptFileError, match=r"dup:v1 more than once"):
        import_bundle(dst, bundle)
    assert not dst.exists()  # nothing at all was written


def test_a_bundle_giving_one_task_two_adapters_is_refused(tmp_path: Path) -> None:
    (v1,) = _version_bytes(tmp_path, "a", "mix", dim=8, adapter="toy")
    _, v2 = _version_bytes(tmp_path, "b", "mix", n=2, dim=16, adapter="babyai")
    members = [("m1", v1), ("m2", v2)]
    bundle = _tar(
        tmp_path / "x.bundle",
        [(MANIFEST, _manifest(_entry("mix", 1, "m1", v1), _entry("mix", 2, "m2", v2))), *members],
    )
    dst = GoalBank(tmp_path / "dst")
    with pytest.raises(CorruptFileError, match="a task keeps one adapter"):
        import_bundle(dst, bundle)
    assert not dst.exists()


def test_verify_reports_a_task_with_two_adapters(backend_bank: GoalBank, tmp_path: Path) -> None:
    put_goal(backend_bank, task="mix", dim=8, adapter="toy")
    _, v2 = _version_bytes(tmp_path, "other", "mix", n=2, dim=16, adapter="babyai")
    backend_bank.storage.create(backend_bank.version_key("mix", 2), v2)  # planted behind the bank's back
    report = backend_bank.verify()
    assert not report.ok and any(
        "mix:v2" in p.message and "one adapter" in p.message for p in report.problems
    )


# ---------------------------------------------------------------- hole 4: tar members that lie
def _sparse_member(name: str, realsize: int, data: bytes = b"x" * 512) -> bytes:
    """A GNU sparse tar member ('S'): `data` stored, `realsize` claimed (old-GNU sparse map)."""
    info = tarfile.TarInfo(name)
    info.size = len(data)
    buf = bytearray(info.tobuf(format=tarfile.GNU_FORMAT))
    buf[156:157] = b"S"
    buf[386:398] = tarfile.itn(realsize - len(data), 12, tarfile.GNU_FORMAT)
    buf[398:410] = tarfile.itn(len(data), 12, tarfile.GNU_FORMAT)
    buf[482] = 0
    buf[483:495] = tarfile.itn(realsize, 12, tarfile.GNU_FORMAT)
    buf[148:156] = b" " * 8
    buf[148:155] = b"%06o\x00" % sum(buf[:512])
    pad = b"\0" * (-len(data) % 512)
    return bytes(buf) + data + pad


def _sparse_bundle(path: Path, realsize: int, listed: bool) -> Path:
    head = io.BytesIO()
    entries = [{"task": "big", "version": 1, "member": "m", "sha256": "0" * 64}] if listed else []
    _tar(path, [(MANIFEST, _manifest(*entries))])
    raw = path.read_bytes()
    end = len(raw.rstrip(b"\0"))
    end += -end % 512
    head.write(raw[:end] + _sparse_member("m", realsize) + b"\0" * 1024)
    path.write_bytes(head.getvalue())
    return path


@pytest.mark.parametrize("listed", [True, False])
def test_sparse_members_are_refused_before_their_data_is_read(tmp_path: Path, listed: bool) -> None:
    bundle = _sparse_bundle(tmp_path / "s.bundle", 1 << 30, listed)
    assert bundle.stat().st_size < 10_000
    with tarfile.open(bundle) as tar:  # the fixture is what it says: a 1 GiB sparse claim
        assert tar.getmember("m").issparse() and tar.getmember("m").size == 1 << 30
    with pytest.raises(CorruptFileError, match="is a sparse file" if listed else "is not listed in the manifest"):
        import_bundle(GoalBank(tmp_path / "dst"), bundle)


def test_a_sparse_bundle_does_not_grow_memory(tmp_path: Path) -> None:
    """In a fresh child capped at its own size + 256 MiB of address space, importing a 10 KB
    bundle whose member claims 1 GiB is refused cleanly (the old code ran out of memory)."""
    bundle = _sparse_bundle(tmp_path / "s.bundle", 1 << 30, listed=True)
    script = (
        "import resource, sys\n"
        "from goalbank.bank.bundle import import_bundle\n"
        "from goalbank.bank.store import GoalBank\n"
        "from goalbank.errors import CorruptFileError\n"
        "size = int(open('/proc/self/statm').read().split()[0]) * resource.getpagesize()\n"
        "resource.setrlimit(resource.RLIMIT_AS, (size + (256 << 20), resource.RLIM_INFINITY))\n"
        "try:\n"
        "    import_bundle(GoalBank(sys.argv[2]), sys.argv[1])\n"
        "except CorruptFileError as e:\n"
        "    print('refused:', e.message)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", script, str(bundle), str(tmp_path / "dst")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr[-2000:]  # a MemoryError would exit 1 with a traceback
    assert "refused:" in r.stdout and "is a sparse file" in r.stdout


def test_members_larger_than_the_manifest_says_are_refused(tmp_path: Path) -> None:
    (v1,) = _version_bytes(tmp_path, "a", "t")
    entry = {**_entry("t", 1, "m", v1), "size": len(v1) - 1}
    bundle = _tar(tmp_path / "x.bundle", [(MANIFEST, _manifest(entry)), ("m", v1)])
    with pytest.raises(CorruptFileError, match="claims"):
        import_bundle(GoalBank(tmp_path / "dst"), bundle)
    late = _tar(tmp_path / "late.bundle", [("m", v1), (MANIFEST, _manifest(_entry("t", 1, "m", v1)))])
    with pytest.raises(CorruptFileError, match="at the start"):
        import_bundle(GoalBank(tmp_path / "dst"), late)


# ---------------------------------------------------------------- hole 8: housekeeping
def test_old_orphans_in_staging_are_removed_by_the_next_write(tmp_path: Path) -> None:
    bank = GoalBank(tmp_path / "b")
    put_goal(bank)
    staging = tmp_path / "b" / ".tmp"
    old, young = staging / "111-dead", staging / "222-busy"
    old.write_bytes(b"half a goal")
    young.write_bytes(b"a writer still at work")
    two_hours_ago = time.time() - 7200
    os.utime(old, (two_hours_ago, two_hours_ago))
    put_goal(GoalBank(tmp_path / "b"), seed=1)  # a fresh process's first write sweeps
    assert not old.exists() and young.exists()
    assert bank.verify().orphans == ["222-busy"]
