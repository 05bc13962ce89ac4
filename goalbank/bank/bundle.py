"""Single-file bundles: move whole tasks between banks with every byte checked.

A bundle is an uncommitted tar (never extracted to disk) holding the original version
files byte-for-byte and a manifest with each file's sha256. Import checks the whole bundle,
and every conflict with the target bank, *before* writing anything; it never overwrites a
version, and re-importing the same bundle is a no-op. It goes through the bank's public API
only, so bundles move tasks between any two backends (a directory, memory, an object store).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
from dataclasses import dataclass, field
from pathlib import Path

from goalbank import __version__
from goalbank.bank.format import parse_goal_file
from goalbank.bank.names import check_task_name
from goalbank.bank.storage import AlreadyExists
from goalbank.bank.store import GoalBank, utc_timestamp
from goalbank.errors import ConflictError, CorruptFileError, IncompatibleGoalError

BUNDLE_FORMAT = "goalbank.bundle/1"
MANIFEST = "manifest.json"
_BAD = "the bundle failed its checks; nothing was imported"


def export_bundle(bank: GoalBank, tasks: list[str], output: str | os.PathLike[str]) -> dict:
    """Write `tasks` (all versions, plus current aliases for reference) to one file."""
    entries, blobs = [], []
    for task in tasks:
        for v in bank.require_versions(check_task_name(task)):
            key = bank.version_key(task, v)
            raw = bank.storage.read(key)
            parse_goal_file(raw, bank.storage.describe(key))  # never export damage
            member = f"tasks/{task}/v{v}.safetensors"
            entries.append(
                {"task": task, "version": v, "member": member, "sha256": hashlib.sha256(raw).hexdigest()}
            )
            blobs.append((member, raw))
    manifest = {
        "format": BUNDLE_FORMAT,
        "created_at": utc_timestamp(),
        "goalbank_version": __version__,
        "source": bank.location,
        "entries": entries,
        "aliases": {t: bank.aliases(t) for t in tasks},
    }
    out = Path(output)
    tmp = out.with_name(f".{out.name}.partial")
    with tarfile.open(tmp, "w") as tar:
        for name, data in [(MANIFEST, json.dumps(manifest, indent=1).encode()), *blobs]:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            info.mtime = 0
            tar.addfile(info, io.BytesIO(data))
    os.replace(tmp, out)
    return manifest


@dataclass
class ImportResult:
    imported: list[str] = field(default_factory=list)
    skipped_identical: list[str] = field(default_factory=list)


def _read_bundle(path: Path) -> tuple[dict, dict[str, bytes]]:
    try:
        with tarfile.open(path, "r:") as tar:
            members = {}
            for m in tar.getmembers():
                if not m.isfile():
                    raise CorruptFileError(f"{path}: member {m.name!r} is not a regular file", hint=_BAD)
                f = tar.extractfile(m)
                members[m.name] = f.read() if f else b""
    except (tarfile.TarError, EOFError, OSError) as e:
        raise CorruptFileError(f"{path}: not a readable goalbank bundle ({e})", hint=_BAD) from e
    if MANIFEST not in members:
        raise CorruptFileError(f"{path}: no {MANIFEST}; not a goalbank bundle", hint=_BAD)
    try:
        manifest = json.loads(members.pop(MANIFEST))
    except ValueError as e:
        raise CorruptFileError(f"{path}: manifest is not valid JSON", hint=_BAD) from e
    if not isinstance(manifest, dict) or manifest.get("format") != BUNDLE_FORMAT:
        raise CorruptFileError(f"{path}: unknown bundle format {manifest.get('format')!r}", hint=_BAD)
    return manifest, members


def _planned_versions(path: Path, manifest: dict, members: dict[str, bytes]) -> list[tuple[str, int, bytes]]:
    """Every manifest entry, checked against its bytes; the bundle must hold nothing else."""
    planned: list[tuple[str, int, bytes]] = []
    listed = set()
    for e in manifest.get("entries", []):
        try:
            task, version, member, digest = (
                check_task_name(e["task"]),
                int(e["version"]),
                e["member"],
                e["sha256"],
            )
        except (KeyError, TypeError, ValueError) as err:
            raise CorruptFileError(f"{path}: malformed manifest entry {e!r}", hint=_BAD) from err
        listed.add(member)
        raw = members.get(member)
        if raw is None:
            raise CorruptFileError(f"{path}: {member} is listed but missing", hint=_BAD)
        if hashlib.sha256(raw).hexdigest() != digest:
            raise CorruptFileError(
                f"{path}: {member} fails its sha256 check (damaged in transit?)", hint=_BAD
            )
        parsed = parse_goal_file(raw, f"{path}:{member}")
        if (parsed.meta.task, parsed.meta.version) != (task, version):
            raise CorruptFileError(
                f"{path}: {member} holds {parsed.meta.task}:v{parsed.meta.version}", hint=_BAD
            )
        planned.append((task, version, raw))
    extra = set(members) - listed
    if extra:
        raise CorruptFileError(f"{path}: unlisted members {sorted(extra)[:3]}", hint=_BAD)
    return planned


def _new_versions(
    bank: GoalBank, planned: list[tuple[str, int, bytes]], result: ImportResult
) -> list[tuple[str, int, bytes]]:
    """The versions the bank lacks; identical ones are skipped, different ones refused."""
    todo = []
    conflicts = []
    for task, version, raw in planned:
        key = bank.version_key(task, version)
        if bank.storage.exists(key):
            existing = parse_goal_file(bank.storage.read(key), bank.storage.describe(key)).meta
            incoming = parse_goal_file(raw, key).meta
            if (
                existing.tensor_sha256 == incoming.tensor_sha256
                and existing.to_header() == incoming.to_header()
            ):
                result.skipped_identical.append(f"{task}:v{version}")
                continue
            conflicts.append(f"{task}:v{version}")
        else:
            todo.append((task, version, raw))
    if conflicts:
        raise ConflictError(
            f"the bank already has different versions at {', '.join(conflicts)}; nothing was imported",
            hint="import into a bank without those tasks, or export under a new task name; versions are never overwritten",
        )
    for task, version, raw in todo:  # the same rule as `put`, from the same code
        m = parse_goal_file(raw, "bundle").meta
        problems = bank.compatibility_problems(
            task, adapter=m.adapter, goal_shape=m.goal_shape, dtype=m.goal_dtype
        )
        if problems:
            raise IncompatibleGoalError(
                f"{task}:v{version} in the bundle disagrees with the bank's {task}: "
                + "; ".join(problems)
                + "; nothing was imported",
                hint="import it under another bank or task name",
            )
    return todo


def import_bundle(bank: GoalBank, path: str | os.PathLike[str]) -> ImportResult:
    """Add the bundle's versions to `bank`; all-or-nothing on any check failure."""
    path = Path(path)
    manifest, members = _read_bundle(path)
    planned = _planned_versions(path, manifest, members)
    result = ImportResult()
    todo = _new_versions(bank, planned, result)
    bank.init()
    for task, version, raw in todo:
        with bank.task_lock(task):
            try:
                bank.storage.create(bank.version_key(task, version), raw)
            except AlreadyExists as e:
                raise ConflictError(
                    f"{task}:v{version} appeared while importing; re-run the import",
                    hint="re-running is safe: identical versions are skipped",
                ) from e
        result.imported.append(f"{task}:v{version}")
    return result
