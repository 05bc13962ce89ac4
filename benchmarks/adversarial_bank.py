"""An adversarial pass over the bank: concurrent writers, SIGKILLs, byte mutations, bad inputs.

    python benchmarks/adversarial_bank.py [--writers 4] [--puts 10] [--kills 10] [--mutations 0]

Prints, for each attack, how many were tried and how many the bank caught (or survived).
`--mutations 0` flips every byte of one version file; a positive number samples that many.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from goalbank.bank.bundle import BUNDLE_FORMAT, MANIFEST, export_bundle, import_bundle, write_tar
from goalbank.bank.signing import generate_key, sign_version
from goalbank.bank.storage import MemoryStorage
from goalbank.bank.store import GoalBank
from goalbank.deploy import load
from goalbank.errors import GoalbankError


@dataclass
class Tally:
    name: str
    tried: int = 0
    caught: int = 0

    def line(self) -> str:
        pct = 100.0 * self.caught / self.tried if self.tried else 0.0
        return f"{self.name:<28} {self.caught:>6} / {self.tried:<6} caught ({pct:.1f}%)"


def _put(bank: GoalBank, task: str, i: int, **kw) -> object:
    kw.setdefault("prompt", "p")
    kw.setdefault("adapter", "a")
    kw.setdefault("policy_fingerprint", "fp")
    return bank.put(task, torch.full((64,), float(i)), **kw)


def writer_main(root: str, task: str, n: int) -> None:
    """One writer process: `n` puts (forever if n < 0), printing each version."""
    bank = GoalBank(root, lock_timeout=120)
    print("ready", flush=True)
    i = 0
    while n < 0 or i < n:
        print(_put(bank, task, i, provenance={"pid": os.getpid(), "i": i}).version, flush=True)
        i += 1


def _spawn(root: Path, task: str, n: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, __file__, "--writer", str(root), task, str(n)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )


def concurrent_writers(tmp: Path, writers: int, puts: int) -> Tally:
    root = tmp / "concurrent"
    procs = [_spawn(root, "race", puts) for _ in range(writers)]
    for p in procs:
        p.wait(timeout=600)
    bank = GoalBank(root)
    t = Tally("concurrent puts kept", writers * puts)
    t.caught = len(bank.versions("race")) if bank.exists() and bank.verify().ok else 0
    return t


def kills(tmp: Path, n: int) -> Tally:
    root = tmp / "kills"
    t = Tally("SIGKILLs survived (verifies)", n)
    for _ in range(n):
        p = _spawn(root, "killed", -1)
        assert p.stdout is not None
        p.stdout.readline()  # ready
        time.sleep(random.uniform(0.05, 0.4))
        p.send_signal(signal.SIGKILL)
        p.wait()
        bank = GoalBank(root)
        t.caught += bank.exists() and bank.verify().ok
    return t


def mutations(limit: int) -> Tally:
    bank = GoalBank(storage=MemoryStorage("mutations"))
    _put(bank, "m", 0, metrics={"id": {"mean": 0.5, "n": 10}})
    key = bank.version_key("m", 1)
    good = bank.storage.read(key)
    positions = (
        list(range(len(good))) if limit <= 0 else random.sample(range(len(good)), min(limit, len(good)))
    )
    t = Tally("single-byte mutations", len(positions))
    for pos in positions:
        bad = bytearray(good)
        bad[pos] ^= 1 << random.randrange(8)
        bank.storage.replace(key, bytes(bad))
        t.caught += not bank.verify().ok
    bank.storage.replace(key, good)
    return t


def _tar(path: Path, members: list[tuple[str, bytes]]) -> Path:
    write_tar(path, members)
    return path


def _sparse_bundle(path: Path) -> Path:
    """A manifest, then a GNU sparse member claiming 1 GiB (old-GNU sparse map)."""
    _tar(path, [(MANIFEST, json.dumps({"format": BUNDLE_FORMAT, "entries": []}).encode())])
    raw = path.read_bytes()
    end = len(raw.rstrip(b"\0"))
    end += -end % 512
    info = tarfile.TarInfo("m")
    info.size = 512
    buf = bytearray(info.tobuf(format=tarfile.GNU_FORMAT))
    buf[156:157] = b"S"
    buf[386:398] = tarfile.itn((1 << 30) - 512, 12, tarfile.GNU_FORMAT)
    buf[398:410] = tarfile.itn(512, 12, tarfile.GNU_FORMAT)
    buf[483:495] = tarfile.itn(1 << 30, 12, tarfile.GNU_FORMAT)
    buf[148:156] = b" " * 8
    buf[148:155] = b"%06o\x00" % sum(buf[:512])
    path.write_bytes(raw[:end] + bytes(buf) + b"x" * 512 + b"\0" * 1024)
    return path


def _dup_bundle(tmp: Path) -> Path:
    a, b = GoalBank(tmp / "dup-a"), GoalBank(tmp / "dup-b")
    _put(a, "dup", 0)
    _put(b, "dup", 1)
    raws = [x.storage.read(x.version_key("dup", 1)) for x in (a, b)]
    entries = [
        {"task": "dup", "version": 1, "member": f"m{i}", "sha256": hashlib.sha256(r).hexdigest()}
        for i, r in enumerate(raws)
    ]
    manifest = json.dumps({"format": BUNDLE_FORMAT, "entries": entries}).encode()
    return _tar(tmp / "dup.bundle", [(MANIFEST, manifest), ("m0", raws[0]), ("m1", raws[1])])


def bad_inputs(tmp: Path) -> Tally:
    bank = GoalBank(tmp / "bad")
    _put(bank, "t", 0)
    key = tmp / "release"
    generate_key(key)
    unsigned = tmp / "unsigned"
    cases: list[Callable[[], object]] = [
        lambda: bank.get(123),  # type: ignore[arg-type]
        lambda: bank.get("../etc"),
        lambda: bank.get("t:v9"),
        lambda: bank.get("t@nope"),
        lambda: _put(bank, "t", 1, metrics={"id": {"mean": 0.5, "n": 1, "ci": [float("nan")]}}),
        lambda: _put(bank, "t", 1, metrics={"id": {"mean": np.float32("nan"), "n": 1}}),
        lambda: _put(bank, "t", 1, prompt={"kind": "text", "w": float("inf")}),
        lambda: _put(bank, "t", 1, provenance={"x": object()}),
        lambda: _put(bank, "t", 1, adapter="other"),
        lambda: _put(bank, "fresh", 1, parent=4),
        lambda: bank.put(
            "t", torch.full((64,), float("nan")), prompt="p", adapter="a", policy_fingerprint="fp"
        ),
        lambda: bank.tag("t", "latest"),
        lambda: bank.tag("t", "prod", expected="v7"),
        lambda: bank.tag("t", "prod", expected="first"),
        lambda: GoalBank(tmp / "no" / "such").verify(),
        lambda: GoalBank(Path(__file__).parent).get("t"),
        lambda: export_bundle(bank, ["t"], tmp / "missing" / "x.bundle"),
        lambda: import_bundle(GoalBank(tmp / "dst"), _sparse_bundle(tmp / "sparse.bundle")),
        lambda: import_bundle(GoalBank(tmp / "dst"), _dup_bundle(tmp)),
        lambda: import_bundle(GoalBank(tmp / "dst"), tmp / "release.pub"),
        lambda: load("t", bank, trusted_keys=[str(key) + ".pub"]),
        lambda: sign_version(bank, "t", unsigned),
        lambda: load("t", bank, trusted_keys=[key]),  # a private key is not a public key file
    ]
    t = Tally("bad inputs refused cleanly", len(cases))
    for case in cases:
        try:
            case()
        except GoalbankError:
            t.caught += 1
        except Exception as e:  # an unclean error: counted as missed, and shown
            print(f"  unclean: {type(e).__name__}: {e}", file=sys.stderr)
    return t


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--writer":
        return writer_main(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--writers", type=int, default=4)
    ap.add_argument("--puts", type=int, default=10)
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--mutations", type=int, default=0, help="0: every byte of one version file")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    random.seed(args.seed)
    with tempfile.TemporaryDirectory(prefix="goalbank-adversarial-") as d:
        tmp = Path(d)
        tallies = [
            concurrent_writers(tmp, args.writers, args.puts),
            kills(tmp, args.kills),
            mutations(args.mutations),
            bad_inputs(tmp),
        ]
    for t in tallies:
        print(t.line())
    return None


if __name__ == "__main__":
    main()
