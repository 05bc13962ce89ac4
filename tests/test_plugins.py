"""Adapter plug-ins: the template in examples/adapter-template installs for real and works like a
built-in family; a broken plug-in is reported, never fatal; listing stays light."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]
TEMPLATE = ROOT / "examples" / "adapter-template"
#: what listing must never import: torch, and every family's simulator or model stack
HEAVY = ("torch", "minigrid", "minestudio", "lerobot", "transformers", "gymnasium")
#: how a user installs a plug-in, offline: a wheel built with the setuptools already installed
PIP_INSTALL = ["-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index", "-q"]


def _with_path(*folders: Path) -> dict[str, str]:
    parts = [str(f) for f in folders] + [p for p in [os.environ.get("PYTHONPATH")] if p]
    return {"PYTHONPATH": os.pathsep.join(parts)}


@pytest.fixture(scope="module")
def template_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The template, installed the way a user installs a plug-in (a wheel build, offline)."""
    tmp = tmp_path_factory.mktemp("plugin")
    src = shutil.copytree(TEMPLATE, tmp / "src")  # builds write egg-info/build folders beside it
    site = tmp / "site"
    subprocess.run(
        [sys.executable, *PIP_INSTALL, "--disable-pip-version-check", "--target", str(site), str(src)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return site


@pytest.fixture
def broken_site(tmp_path: Path) -> Path:
    """A site folder holding one installed distribution whose entry points are all broken."""
    dist = tmp_path / "site" / "goalbank_broken-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: goalbank-broken\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[goalbank.adapters]\n"
        "ghost = goalbank_ghost_module:FAMILY\n"  # the module does not exist
        "notafamily = json:dumps\n"  # resolves, but to something else
        "toy = goalbank.adapters.babyai:FAMILY\n"  # claims a built-in's name
    )
    return tmp_path / "site"


def test_template_is_listed_and_tunes_like_a_built_in(template_site: Path, tmp_path: Path) -> None:
    env = _with_path(template_site)
    r = run_cli("adapters", "--json", env=env)
    assert r.returncode == 0, r.stderr
    rows = {a["name"]: a for a in json.loads(r.stdout)}
    assert rows["corridor"]["package"] == "goalbank-corridor" and rows["corridor"]["ready"]
    assert not rows["corridor"]["broken"] and rows["toy"]["package"] == "goalbank"
    r = run_cli("tasks", "--json", env=env)
    assert r.returncode == 0, r.stderr
    tasks = {t["name"]: t for t in json.loads(r.stdout)}
    assert tasks["corridor_right"]["family"] == "corridor" and tasks["corridor_right"]["ready"]
    bank = tmp_path / "bank"
    r = run_cli("tune", "corridor_right", "--json", bank=bank, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads(r.stdout)
    assert report["adapter"] == "corridor" and report["iterations"], "the plug-in's tune ran no iteration"
    assert report["iterations"][0]["n_rollouts"] > 0 and "optimize" in report["iterations"][0]
    r = run_cli("list", "--json", bank=bank, env=env)
    assert r.returncode == 0, r.stderr
    (goal,) = [g for g in json.loads(r.stdout) if g["task"] == "corridor_right"]
    assert goal["adapter"] == "corridor" and goal["versions"] == 1 + sum(
        it["version"] is not None for it in report["iterations"]
    )


def test_a_broken_plugin_is_reported_and_breaks_nothing_else(broken_site: Path, tmp_path: Path) -> None:
    env = _with_path(broken_site)
    r = run_cli("adapters", "--json", env=env)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    broken = {a["name"]: a for a in rows if a["broken"]}
    assert set(broken) == {"ghost", "notafamily", "toy"}
    assert "ModuleNotFoundError" in broken["ghost"]["error"] and not broken["ghost"]["ready"]
    assert broken["ghost"]["package"] == "goalbank-broken"
    assert "not a goalbank.registry.Family" in broken["notafamily"]["error"]
    assert "named 'toy' but its Family is named 'babyai'" in broken["toy"]["error"]
    good = {a["name"]: a for a in rows if not a["broken"]}
    assert good["toy"]["package"] == "goalbank" and "babyai" in good  # the built-ins still load
    table = run_cli("adapters", env=env)
    assert table.returncode == 0 and "broken" in table.stdout and "ghost" in table.stdout
    # a task of the broken family is still listed, as not ready and why; tuning it says why
    spec = (ROOT / "adapters" / "toy" / "tasks" / "toy_right.toml").read_text()
    (tmp_path / "tasks").mkdir()
    (tmp_path / "tasks" / "haunted.toml").write_text(
        spec.replace('name = "toy_right"', 'name = "haunted"').replace('family = "toy"', 'family = "ghost"')
    )
    r = run_cli("tasks", "--json", "--tasks-dir", str(tmp_path / "tasks"), env=env)
    assert r.returncode == 0, r.stderr
    tasks = {t["name"]: t for t in json.loads(r.stdout)}
    assert not tasks["haunted"]["ready"] and "broken" in tasks["haunted"]["missing"][0]
    assert tasks["toy_right"]["ready"] and "'ghost' failed to load" in r.stderr
    r = run_cli("tune", "haunted", "--tasks-dir", str(tmp_path / "tasks"), bank=tmp_path / "b", env=env)
    assert r.returncode == 2 and "installed but broken" in r.stderr and "goalbank-broken" in r.stderr


@pytest.mark.parametrize("command", ["tasks", "adapters"])
def test_listing_imports_neither_torch_nor_a_simulator(command: str, template_site: Path) -> None:
    """Every family's package is imported to list it (the template's included): all stay light."""
    code = (
        "import contextlib, io, sys\n"
        f"sys.argv = ['goalbank', {command!r}, '--json']\n"
        "from goalbank.cli.app import main\n"
        "out = io.StringIO()\n"
        "with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):\n"
        "    main()\n"
        "assert 'corridor' in out.getvalue(), out.getvalue()[-2000:]\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, **_with_path(template_site)},
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout
