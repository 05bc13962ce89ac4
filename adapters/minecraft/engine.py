"""Is MineStudio's Minecraft engine usable here? Checked up front, launching nothing.

MineStudio's own `check_engine()` asks on stdin whether to download the engine and calls
`exit(0)` on "no"; a tune that reached it would stop halfway (or hang). We check the same
jar path, plus Java and a virtual display, before any weights are loaded or rollouts begin.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from goalbank.errors import MissingDependencyError

ENGINE_JAR = Path("engine", "build", "libs", "mcprec-6.13.jar")

INSTALL = (
    "install the Python side with `pip install 'goalbank[minecraft]' && pip install --no-deps -r "
    "requirements-minestudio.txt`; download the engine once (needs Hugging Face access) with "
    "`python -c 'from minestudio.simulator.entry import download_engine; download_engine()'`, or unzip "
    "engine.zip from the hub dataset CraftJarvis/SimulatorEngine into $MINESTUDIO_DIR; install JDK 8 "
    "(`apt install openjdk-8-jdk`) and a virtual display (`apt install xvfb`, or VirtualGL's vglrun on a "
    "GPU machine). README, section Minecraft."
)


def minestudio_dir() -> Path:
    """Where MineStudio looks for its engine (utils/temp.py), computed without its makedirs."""
    return Path(os.environ.get("MINESTUDIO_DIR") or Path(tempfile.gettempdir()) / "MineStudio")


def simulator_problems() -> list[str]:
    """Everything missing for MinecraftSim to start; empty when it can."""
    problems = []
    if importlib.util.find_spec("minestudio") is None:
        problems.append("the minestudio package is not installed")
    jar = minestudio_dir() / ENGINE_JAR
    if not jar.is_file():
        problems.append(f"the simulator engine is not downloaded (no {jar})")
    if shutil.which("java") is None:
        problems.append("no `java` on PATH (the engine needs JDK 8)")
    if shutil.which("xvfb-run") is None and shutil.which("vglrun") is None:
        problems.append("no virtual display (`xvfb-run` or `vglrun` on PATH)")
    return problems


def require_simulator(spec: Any = None) -> None:
    problems = simulator_problems()
    if problems:
        task = f" for task {spec.name}" if spec is not None and getattr(spec, "name", None) else ""
        raise MissingDependencyError(
            f"the Minecraft simulator cannot run here{task}: " + "; ".join(problems), hint=INSTALL
        )
