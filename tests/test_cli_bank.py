"""The real `goalbank` command, run as a process: output, --json, exit codes, start-up cost."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from goalbank.bank.store import GoalBank
from tests.conftest import bank_state, put_goal, run_cli


@pytest.fixture
def filled(tmp_path: Path) -> GoalBank:
    b = GoalBank(tmp_path / "bank")
    for i in range(3):
        put_goal(
            b,
            seed=i,
            parent=i or None,
            method="pgt-dpo",
            metrics={"id": {"mean": 0.2 + 0.1 * i, "lo": 0.1, "hi": 0.5, "n": 500, "seed_set": "id"}},
        )
    put_goal(b, task="wood")
    b.tag("obsidian:v2", "prod", reason="release")
    return b


def test_list_show_history_json(filled: GoalBank) -> None:
    out = run_cli("list", "--json", bank=filled.root)
    assert out.returncode == 0, out.stderr
    rows = {r["task"]: r for r in json.loads(out.stdout)}
    assert rows["obsidian"]["versions"] == 3 and rows["obsidian"]["aliases"] == {"prod": 2}
    out = run_cli("list", "obsidian", "--json", bank=filled.root)
    assert [r["aliases"] for r in json.loads(out.stdout)] == [[], ["prod"], []]
    show = json.loads(run_cli("show", "obsidian@prod", "--json", bank=filled.root).stdout)
    assert show["version"] == 2 and show["parent"] == 1 and show["aliases"] == ["prod"]
    hist = json.loads(run_cli("history", "obsidian", "--json", bank=filled.root).stdout)
    assert [e["kind"] for e in hist["events"]] == ["version"] * 3 + ["move"]
    table = run_cli("list", bank=filled.root)
    assert table.returncode == 0 and "obsidian" in table.stdout and "prod→v2" in table.stdout


def test_tag_cas_and_rollback(filled: GoalBank) -> None:
    r = run_cli("tag", "obsidian:v3", "prod", "--expect", "v1", bank=filled.root)
    assert r.returncode == 2 and "points to v2, not v1" in r.stderr
    assert run_cli("tag", "obsidian:v3", "prod", "--expect", "v2", bank=filled.root).returncode == 0
    r = run_cli("rollback", "obsidian", "prod", "--json", bank=filled.root)
    assert r.returncode == 0 and json.loads(r.stdout)["new"] == 2
    assert filled.aliases("obsidian") == {"prod": 2}


def test_diff(filled: GoalBank) -> None:
    d = json.loads(run_cli("diff", "obsidian:v1", "obsidian:v3", "--json", bank=filled.root).stdout)
    a, b = filled.get("obsidian:v1").goal.double(), filled.get("obsidian:v3").goal.double()
    assert d["l2"] == pytest.approx(float((a - b).norm()), rel=1e-9)
    assert d["cosine"] == pytest.approx(float(a @ b / (a.norm() * b.norm())), rel=1e-9)
    assert d["metrics"]["id"]["delta"] == pytest.approx(0.2)
    same = json.loads(run_cli("diff", "obsidian:v2", "obsidian@prod", "--json", bank=filled.root).stdout)
    assert same["l2"] == 0.0 and same["cosine"] == pytest.approx(1.0)


def test_verify_exit_codes_name_the_file(filled: GoalBank) -> None:
    assert run_cli("verify", bank=filled.root).returncode == 0
    p = filled.root / "tasks" / "wood" / "v1.safetensors"
    b = bytearray(p.read_bytes())
    b[-1] ^= 0xFF
    p.write_bytes(bytes(b))
    r = run_cli("verify", bank=filled.root)
    assert r.returncode == 1 and str(p) in r.stdout and "checksum mismatch" in r.stdout
    assert run_cli("verify", "obsidian", bank=filled.root).returncode == 0
    rep = json.loads(run_cli("verify", "--json", bank=filled.root).stdout)
    assert rep["ok"] is False and rep["problems"][0]["location"] == str(p)
    r = run_cli("show", "wood", bank=filled.root)  # the header is intact, so show still works ...
    assert r.returncode == 0
    r = run_cli("diff", "wood", "obsidian", bank=filled.root)  # ... but reading the tensor does not
    assert r.returncode == 2 and "checksum mismatch" in r.stderr and "goalbank verify" in r.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["show", "dirt"], "unknown task 'dirt'"),
        (["show", "obsidian:v9"], "no version v9"),
        (["show", "obsidian@staging"], "no alias 'staging'"),
        (["show", "../../etc"], "invalid task name"),
        (["tag", "obsidian", "latest"], "reserved"),
        (["tag", "obsidian", "Prod!"], "invalid alias"),
        (["rollback", "wood", "prod"], "no earlier target"),
        (["tag", "obsidian", "prod", "--expect", "banana"], "not vN or none"),
        (["import", "/nonexistent.goalbank"], "not a readable goalbank bundle"),
    ],
)
def test_bad_input_is_a_clear_error_and_changes_nothing(
    filled: GoalBank, args: list[str], message: str
) -> None:
    before = bank_state(filled.root)
    r = run_cli(*args, bank=filled.root)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert bank_state(filled.root) == before


def test_export_import_via_cli(filled: GoalBank, tmp_path: Path) -> None:
    out = tmp_path / "b.goalbank"
    assert run_cli("export", "obsidian", "wood", "-o", str(out), bank=filled.root).returncode == 0
    r = run_cli("import", str(out), "--json", bank=tmp_path / "other")
    assert r.returncode == 0 and len(json.loads(r.stdout)["imported"]) == 4
    assert GoalBank(tmp_path / "other").verify().ok


@pytest.mark.parametrize(
    "command",
    [
        ["list"],
        ["show", "obsidian"],
        ["history", "obsidian"],
        ["verify"],
        ["diff", "obsidian:v1", "obsidian:v2"],
        ["list", "obsidian"],
    ],
)
def test_read_only_commands_never_import_torch(filled: GoalBank, command: list[str]) -> None:
    code = (
        "import sys, runpy; sys.argv = ['goalbank', *sys.argv[1:]]\n"
        "try:\n    runpy.run_module('goalbank.cli.app', run_name='__main__')\n"
        "except SystemExit as e:\n    assert not e.code, e.code\n"
        "heavy = [m for m in ('torch', 'safetensors.torch') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, *command, "--bank", str(filled.root)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr[-2000:]


def test_run_folders_beside_the_bank_are_not_bank_data(filled: GoalBank) -> None:
    """`<bank>/runs` holds tuning runs (the default runs root); no command treats it as goals."""
    before = json.loads(run_cli("list", "--json", bank=filled.root).stdout)
    checked = json.loads(run_cli("verify", "--json", bank=filled.root).stdout)["checked_files"]
    runs = filled.default_runs_root()
    assert runs == filled.root / "runs"
    (runs / "obsidian" / "abc-seed0" / "iter-1").mkdir(parents=True)
    (runs / "obsidian" / "abc-seed0" / "iter-1" / "goal.safetensors").write_bytes(b"scratch")
    (runs / "tasks" / "ghost").mkdir(parents=True)
    assert json.loads(run_cli("list", "--json", bank=filled.root).stdout) == before
    rep = json.loads(run_cli("verify", "--json", bank=filled.root).stdout)
    assert rep["ok"] and rep["checked_files"] == checked
    table = run_cli("list", bank=filled.root)
    assert table.returncode == 0 and f"goal bank {filled.location}" in table.stdout


def test_list_fits_80_columns_and_wide_shows_everything(filled: GoalBank) -> None:
    """Issue 16: at 80 columns a task name or a number is never split across lines."""
    import re

    for args in (["list"], ["list", "obsidian"]):
        narrow = run_cli(*args, bank=filled.root, env={"COLUMNS": "80"}).stdout
        header, *table = narrow.splitlines()
        assert header.endswith(str(filled.location)) or header.endswith(f"({filled.location})")  # whole, to copy
        assert max(len(line) for line in table) <= 80
        assert "obsidian" in narrow and not re.search(r"\d\.\d*\s*│\s*\n", narrow)
        rows = [line for line in narrow.splitlines() if line.startswith("│")]
        assert all(re.search(r"│ [0-9.\-]+ |│ - ", row) or "μ" in row for row in rows if "0." in row)
        wide = run_cli(*args, "--wide", bank=filled.root).stdout
        assert "[" in wide  # the CIs
    assert "prompt" in run_cli("list", "--wide", bank=filled.root).stdout


@pytest.mark.parametrize("args", [["eval", "--episodes", "abc"], ["tune", "--nosuch"], ["reproduce", "--workers", "0"],
                                  ["lisst"]])  # fmt: skip
def test_usage_errors_are_one_clear_message_without_a_traceback(args: list[str], tmp_path: Path) -> None:
    """typer >= 0.24 raises its own copy of click's usage errors; they must read as usage errors."""
    r = run_cli(*args, bank=tmp_path / "bank")
    assert r.returncode == 2 and "Error:" in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert not (tmp_path / "bank").exists()
