"""The family registry: every family comes from a `goalbank.adapters` entry point, built-ins
included; broken or conflicting plug-ins are reported, not dropped; families stay separate."""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from goalbank import registry
from goalbank.errors import GoalbankError, NotFoundError

ROOT = Path(__file__).resolve().parents[1]
BUILT_INS = ("babyai", "groot", "openvla", "smolvla", "steve1", "toy")


def _install(site: Path, dist: str, entry_points: str, files: dict[str, str] | None = None) -> None:
    """A minimal installed distribution: metadata, entry points and module files."""
    info = site / f"{dist.replace('-', '_')}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[goalbank.adapters]\n" + entry_points)
    for name, text in (files or {}).items():
        (site / name).parent.mkdir(parents=True, exist_ok=True)
        (site / name).write_text(text)


@pytest.fixture
def site(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A folder on sys.path for this test's plug-ins; discovery is refreshed around the test."""
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.refresh()
    yield tmp_path
    registry.refresh()


def test_built_ins_are_entry_points_of_goalbank() -> None:
    import importlib

    found = registry.discover()
    assert set(BUILT_INS) <= set(found.families)
    for name in BUILT_INS:
        assert found.packages[name] == "goalbank"
        package = found.families[name].adapter.partition(":")[0].rsplit(".", 1)[0]
        assert importlib.import_module(package).FAMILY is found.families[name]


def test_broken_plugins_are_kept_with_their_error(site: Path) -> None:
    _install(site, "ghosts", "ghost = ghost_pkg_that_is_missing:FAMILY\nodd = json:dumps\n")
    _install(
        site,
        "crashy",
        "crashy = crashy_pkg:FAMILY\n",
        {"crashy_pkg/__init__.py": "raise RuntimeError('boom')\n"},
    )
    broken = {p.name: p for p in registry.broken_plugins()}
    assert set(broken) == {"ghost", "odd", "crashy"}
    assert broken["ghost"].distribution == "ghosts" and "ModuleNotFoundError" in broken["ghost"].error
    assert (
        "RuntimeError: boom" in broken["crashy"].error
        and "not a goalbank.registry.Family" in broken["odd"].error
    )
    assert "toy" in registry.families()  # the others still load
    with pytest.raises(GoalbankError, match="installed but broken") as e:
        registry.get_family("crashy")
    assert "crashy_pkg:FAMILY" in e.value.message and "boom" in e.value.message
    with pytest.raises(NotFoundError, match="unknown adapter 'nope'") as e:
        registry.get_family("nope")
    assert "toy" in (e.value.hint or "")


def test_a_second_family_of_one_name_is_reported_not_merged(site: Path) -> None:
    family = (
        "from goalbank.registry import Family\n"
        "FAMILY = Family(name='toy', description='an impostor', adapter='x:y', env='x:y')\n"
    )
    _install(site, "impostor", "toy = impostor_pkg:FAMILY\n", {"impostor_pkg/__init__.py": family})
    found = registry.discover()
    # sys.path order decides, as for imports; the other claim is listed, with who holds the name
    assert found.families["toy"].description == "an impostor" and found.packages["toy"] == "impostor"
    (clash,) = [p for p in found.broken if p.name == "toy"]
    assert clash.distribution == "goalbank" and "impostor_pkg:FAMILY" in clash.error


def test_a_distribution_found_twice_contributes_its_entry_points_once(site: Path) -> None:
    # e.g. the stale goalbank.egg-info a wheel build leaves in a checkout, seen before the install
    _install(site, "goalbank", "toy = goalbank.adapters.toy:FAMILY\n")
    found = registry.discover()
    assert set(BUILT_INS) <= set(found.families) and not found.broken


def test_no_adapter_imports_another() -> None:
    """Families share code only through shared modules (minecraft/, lerobot_envs/, soft_prompt)."""
    for family in BUILT_INS:
        others = tuple(f"goalbank.adapters.{o}" for o in BUILT_INS if o != family)
        for path in (ROOT / "adapters" / family).glob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                names = [node.module or ""] if isinstance(node, ast.ImportFrom) else []
                names += [a.name for a in node.names] if isinstance(node, ast.Import) else []
                bad = [n for n in names if any(n == o or n.startswith(o + ".") for o in others)]
                assert not bad, f"{path.relative_to(ROOT)} imports {bad[0]}"


def test_option_checks_and_preflights_import_nothing_heavy() -> None:
    """They run whenever a task spec is read or listed, on machines without any extra."""
    code = (
        "import sys\n"
        "from goalbank.registry import families\n"
        "for f in families().values():\n"
        "    f.load('validate_env'); f.load('preflight')\n"
        "heavy = ('torch', 'numpy', 'minigrid', 'minestudio', 'lerobot', 'transformers')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]"
