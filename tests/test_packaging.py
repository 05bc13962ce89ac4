"""The installed import names live under `goalbank.` (no squatting `adapters` or `cli`)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_editable_install_maps_folders_under_goalbank() -> None:
    import goalbank.adapters
    import goalbank.cli

    assert Path(goalbank.adapters.__file__).parent == ROOT / "adapters"
    assert Path(goalbank.cli.__file__).parent == ROOT / "cli"


def test_import_goalbank_is_light() -> None:
    code = "import sys, goalbank; goalbank.GoalBank; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd="/")


def test_wheel_contains_namespaced_packages(tmp_path: Path) -> None:
    # build from a copy: an in-tree build leaves goalbank.egg-info in the repo, whose metadata
    # (without entry points) would then shadow the installed one for processes started there
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", ".demo-bank"))
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(src)],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("goalbank-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "goalbank/adapters/__init__.py" in names and "goalbank/cli/app.py" in names
    assert "goalbank/adapters/babyai/weights/babyai_policy.safetensors" in names  # the embedded default ships
    assert (
        "goalbank/adapters/babyai/tasks/pickup_blue_box.toml" in names
        and "goalbank/adapters/toy/tasks/toy_right.toml" in names
    )
    assert "goalbank/adapters/minecraft/tasks/obsidian.toml" in names
    assert "goalbank/adapters/lerobot_envs/tasks/pusht.toml" in names
    assert "goalbank/baselines/full_finetune.py" in names and "goalbank/adapters/groot/adapter.py" in names
    assert not [n for n in names if n.startswith(("adapters/", "cli/", "tests/"))]
    # every source package is in the wheel (a package missing from pyproject's list fails here)
    mapping = {"goalbank": "goalbank", "adapters": "goalbank/adapters", "cli": "goalbank/cli"}
    for src, dst in mapping.items():
        for init in (ROOT / src).rglob("__init__.py"):
            rel = init.relative_to(ROOT / src).as_posix()
            assert f"{dst}/{rel}" in names, f"{src}/{rel} is not packaged: add it to pyproject's packages"
    entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "[goalbank.adapters]" in zipfile.ZipFile(wheel).read(entry_points).decode()
    top = {n.split("/")[0] for n in names if not n.startswith("goalbank-")}
    assert top == {"goalbank"}


def test_generic_names_are_not_installed() -> None:
    code = "import importlib.util as u; assert u.find_spec('adapters') is None and u.find_spec('cli') is None"
    env = {"PATH": "/usr/bin:/bin"}  # no PYTHONPATH: only what the install provides
    subprocess.run([sys.executable, "-c", code], check=True, cwd="/", env=env)
