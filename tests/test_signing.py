"""Signed goals (issue 14): Ed25519 signatures beside immutable versions, checked offline.

Contract tests run on every storage backend; the CLI tests use a real directory bank.
"""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest

from goalbank.bank.bundle import export_bundle, import_bundle
from goalbank.bank.format import GoalMeta, parse_header
from goalbank.bank.signing import (
    FORGED,
    REVOKED,
    SIGNED,
    UNSIGNED,
    UNTRUSTED,
    TrustedKeys,
    generate_key,
    sign_version,
    signature_status,
    verify_signatures,
)
from goalbank.bank.store import GoalBank
from goalbank.deploy import load
from goalbank.errors import UntrustedGoalError
from tests.conftest import bank_snapshot, put_goal, rewrite_object, run_cli


@pytest.fixture
def keys(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / "keys").mkdir()
    out = {}
    for name in ("release", "intruder"):
        generate_key(tmp_path / "keys" / name)
        out[name] = tmp_path / "keys" / name
    return out


def _pub(key: Path) -> Path:
    return key.with_name(key.name + ".pub")


def test_keygen_writes_a_private_key_only_its_owner_can_read(keys: dict[str, Path]) -> None:
    mode = stat.S_IMODE(keys["release"].stat().st_mode)
    assert mode == 0o600 and keys["release"].read_text().startswith("-----BEGIN PRIVATE KEY-----")
    assert _pub(keys["release"]).read_text().startswith("goalbank-ed25519 ")
    with pytest.raises(Exception, match="already exists"):
        generate_key(keys["release"])


def test_sign_then_load_with_trusted_keys(backend_bank: GoalBank, keys: dict[str, Path]) -> None:
    put_goal(backend_bank)
    version_bytes = backend_bank.storage.read(backend_bank.version_key("obsidian", 1))
    with pytest.raises(UntrustedGoalError, match="not signed"):
        load("obsidian", backend_bank, trusted_keys=[_pub(keys["release"])])
    assert sign_version(backend_bank, "obsidian", keys["release"])[0] == "obsidian:v1"
    assert (
        backend_bank.storage.read(backend_bank.version_key("obsidian", 1)) == version_bytes
    )  # never changes
    goal, meta = load("obsidian", backend_bank, trusted_keys=[_pub(keys["release"])])
    assert meta["version"] == 1 and goal.shape == (512,)
    st = signature_status(backend_bank, "obsidian", [_pub(keys["release"])])
    assert st.status == SIGNED and st.ok and len(st.trusted_key_ids) == 1
    assert backend_bank.verify().ok  # the signature object is bank data verify accepts


def _forge_metadata(bank: GoalBank, field: str, value: object) -> None:
    """Edit one metadata field and recompute the (unkeyed) checksum: what an attacker can do."""

    def edit(raw: bytes) -> bytes:
        header = parse_header(raw, "x")
        meta = GoalMeta.from_header(header.metadata, "x")
        forged = GoalMeta(**{**meta.to_dict(), field: value})
        from safetensors.torch import load as st_load
        from safetensors.torch import save as st_save

        return st_save(st_load(raw), metadata=forged.to_header())

    rewrite_object(bank, bank.version_key("obsidian", 1), edit)


def test_a_forged_metadata_edit_with_a_recomputed_checksum_is_refused(
    backend_bank: GoalBank, keys: dict[str, Path]
) -> None:
    put_goal(backend_bank)
    sign_version(backend_bank, "obsidian", keys["release"])
    _forge_metadata(backend_bank, "policy_fingerprint", "sha256:attacker-policy")
    assert backend_bank.verify().ok  # the unkeyed checksums cannot tell
    with pytest.raises(UntrustedGoalError, match="does not match its tensors and metadata"):
        load("obsidian", backend_bank, trusted_keys=[_pub(keys["release"])])
    assert signature_status(backend_bank, "obsidian", [_pub(keys["release"])]).status == FORGED


def test_a_signature_by_an_untrusted_key_is_refused(backend_bank: GoalBank, keys: dict[str, Path]) -> None:
    put_goal(backend_bank)
    sign_version(backend_bank, "obsidian", keys["intruder"])
    with pytest.raises(UntrustedGoalError, match="not trusted"):
        load("obsidian", backend_bank, trusted_keys=[_pub(keys["release"])])
    assert signature_status(backend_bank, "obsidian", [_pub(keys["release"])]).status == UNTRUSTED


def test_a_signature_by_a_revoked_key_is_reported_revoked(
    backend_bank: GoalBank, keys: dict[str, Path], tmp_path: Path
) -> None:
    put_goal(backend_bank)
    sign_version(backend_bank, "obsidian", keys["release"])
    trusted = tmp_path / "trusted.keys"
    trusted.write_text(
        "# fleet trust list\n"
        f"revoked {_pub(keys['release']).read_text().strip()}\n"
        f"{_pub(keys['intruder']).read_text().strip()}\n"
    )
    assert signature_status(backend_bank, "obsidian", [trusted]).status == REVOKED
    with pytest.raises(UntrustedGoalError, match="revoked"):
        load("obsidian", backend_bank, trusted_keys=[trusted])


def test_a_planted_signature_object_for_a_trusted_key_id_is_forged(
    backend_bank: GoalBank, keys: dict[str, Path]
) -> None:
    """An attacker copies the release key's id and public key into a signature of their own."""
    put_goal(backend_bank)
    put_goal(backend_bank, seed=1)
    sign_version(backend_bank, "obsidian:v1", keys["release"])
    release = TrustedKeys.load([_pub(keys["release"])])
    (key_id,) = release.keys
    real = json.loads(backend_bank.storage.read(f"tasks/obsidian/signatures/v1.{key_id}.json"))
    planted = {**real, "version": 2}
    backend_bank.storage.create(f"tasks/obsidian/signatures/v2.{key_id}.json", json.dumps(planted).encode())
    assert signature_status(backend_bank, "obsidian:v2", release).status == FORGED
    assert [s.status for s in verify_signatures(backend_bank, release)] == [SIGNED, FORGED]


def test_a_bundle_round_trip_keeps_its_signatures(
    make_backend_bank, keys: dict[str, Path], tmp_path: Path
) -> None:
    src = make_backend_bank("src")
    put_goal(src)
    put_goal(src, seed=1)
    sign_version(src, "obsidian:v2", keys["release"])
    manifest = export_bundle(src, ["obsidian"], tmp_path / "b.bundle")
    assert len(manifest["signatures"]) == 1
    dst = make_backend_bank("dst")
    result = import_bundle(dst, tmp_path / "b.bundle")
    assert result.signatures_added == 1
    trusted = [_pub(keys["release"])]
    assert [s.status for s in verify_signatures(dst, TrustedKeys.load(trusted))] == [UNSIGNED, SIGNED]
    load("obsidian:v2", dst, trusted_keys=trusted)
    before = bank_snapshot(dst)
    assert import_bundle(dst, tmp_path / "b.bundle").signatures_added == 0  # idempotent
    assert bank_snapshot(dst) == before


def test_cli_keygen_sign_and_verify_trusted(tmp_path: Path) -> None:
    bank = GoalBank(tmp_path / "bank")
    put_goal(bank)
    put_goal(bank, task="wood")
    key = tmp_path / "release"
    assert run_cli("keygen", str(key)).returncode == 0
    pub = str(key) + ".pub"
    r = run_cli("verify", "--trusted", pub, bank=bank.root)
    assert r.returncode == 1 and "obsidian:v1: unsigned" in r.stdout
    assert run_cli("sign", "obsidian", "--key", str(key), bank=bank.root).returncode == 0
    assert run_cli("sign", "wood:v1", "--key", str(key), bank=bank.root).returncode == 0
    r = run_cli("verify", "--trusted", pub, "--json", bank=bank.root)
    assert r.returncode == 0, r.stdout
    assert [s["status"] for s in json.loads(r.stdout)["signatures"]] == ["signed", "signed"]
    assert run_cli("verify", bank=bank.root).returncode == 0  # without --trusted: integrity only
    r = run_cli("sign", "obsidian", "--key", str(tmp_path / "nope"), bank=bank.root)
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_eval_reports_signature_status_and_fails_an_unsigned_goal(tmp_path: Path) -> None:
    """`eval --trusted KEYS`: a goal without a valid trusted signature fails the gate."""
    b = tmp_path / "bank"
    tune = run_cli("tune", "toy_right", "--iterations", "1", "--rollouts", "120", "--epochs", "10",
                   "--eval-episodes", "100", "--start-from", "prompt", bank=b)
    assert tune.returncode == 0, tune.stderr[-2000:]
    key = tmp_path / "release"
    assert run_cli("keygen", str(key)).returncode == 0
    pub = str(key) + ".pub"
    r = run_cli("eval", "--all", "--trusted", pub, "--json", bank=b)
    (res,) = json.loads(r.stdout)["results"]
    assert r.returncode == 1 and res["signature"]["status"] == "unsigned" and res["failed"]
    assert run_cli("sign", res["ref"], "--key", str(key), bank=b).returncode == 0
    r = run_cli("eval", "--all", "--trusted", pub, bank=b)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert f"{res['ref']}: signature signed" in r.stdout


def test_a_key_known_only_by_its_id_can_be_revoked_and_one_path_is_one_file(
    backend_bank: GoalBank, keys: dict[str, Path], tmp_path: Path
) -> None:
    put_goal(backend_bank)
    _, key_id = sign_version(backend_bank, "obsidian", keys["release"])
    trusted = tmp_path / "trusted.keys"
    trusted.write_text(f"{_pub(keys['release']).read_text().strip()}\nrevoked {key_id}  # leaked\n")
    assert signature_status(backend_bank, "obsidian", [trusted]).status == REVOKED
    assert signature_status(backend_bank, "obsidian", str(_pub(keys["release"]))).status == SIGNED  # not per character
    goal, _ = load("obsidian", backend_bank, trusted_keys=_pub(keys["release"]))
    assert goal.numel() > 0


def test_signing_over_a_bogus_object_under_the_keys_name_fails_loudly(
    backend_bank: GoalBank, keys: dict[str, Path]
) -> None:
    put_goal(backend_bank)
    key_id = TrustedKeys.load([_pub(keys["release"])]).keys.popitem()[0]
    backend_bank.storage.create(f"tasks/obsidian/signatures/v1.{key_id}.json", b'{"junk": true}')
    with pytest.raises(Exception, match="not a valid signature"):
        sign_version(backend_bank, "obsidian", keys["release"])


def test_a_stray_signature_object_does_not_break_export(tmp_path: Path, keys: dict[str, Path]) -> None:
    src = GoalBank(tmp_path / "src")
    put_goal(src)
    sign_version(src, "obsidian", keys["release"])
    key_id = TrustedKeys.load([_pub(keys["release"])]).keys.popitem()[0]
    src.storage.create(f"tasks/obsidian/signatures/v7.{key_id}.json", b"{}")  # no version 7 exists
    export_bundle(src, ["obsidian"], tmp_path / "b.bundle")
    dst = GoalBank(tmp_path / "dst")
    import_bundle(dst, tmp_path / "b.bundle")
    assert signature_status(dst, "obsidian", [_pub(keys["release"])]).status == SIGNED
