"""The shipped Minecraft task specs: all 18 load, validate and are discoverable."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from goalbank.cli.app import app
from typer.testing import CliRunner

from goalbank.errors import TaskSpecError
from goalbank.tasks import load_task, load_task_file, with_family
from tests.conftest import run_cli

pytestmark = pytest.mark.minecraft

PAPER_TASKS = {  # the paper's 17 evaluated tasks (SkillForge + obsidian) and the people-ranked one
    "obsidian",
    "wood",
    "dirt",
    "seagrass",
    "wool",
    "stonecutter",
    "enchant",
    "ladder",
    "crafting_table",
    "explore_mine",
    "explore_chest",
    "hunt",
    "combat",
    "plant",
    "pumpkin",
    "bow",
    "flint",
    "explore_climb",
}
TASKS_DIR = Path(__file__).resolve().parents[1] / "adapters" / "minecraft" / "tasks"


@pytest.mark.parametrize("name", sorted(PAPER_TASKS))
def test_every_shipped_task_loads_and_validates(name: str) -> None:
    spec = load_task(name)
    assert spec.family == "groot" and spec.name == name and spec.max_steps > 0
    assert spec.prompt.get("text"), "STEVE-1 needs an instruction"
    assert {"id", "ood"} <= set(spec.eval) and spec.source
    if spec.ranking == "reward":
        assert spec.env["rewards"], "a reward-ranked task needs a reward definition"
    assert spec.split("ood").options != spec.split("id").options or name == "explore_climb"


def test_task_set_matches_the_paper() -> None:
    shipped = {p.stem for p in TASKS_DIR.glob("*.toml")}
    assert shipped == PAPER_TASKS
    assert load_task("explore_climb").ranking == "human"
    obsidian = load_task("obsidian")
    assert Path(obsidian.prompt["video"]).name == "collect_obsidian.mp4"


def test_a_task_can_be_run_by_steve1_but_not_by_another_environments_policy() -> None:
    spec = load_task("obsidian")
    assert with_family(spec, "steve1").family == "steve1"
    with pytest.raises(TaskSpecError, match="acts in another one"):
        with_family(spec, "babyai")


def test_bad_minecraft_options_name_file_and_field(tmp_path: Path) -> None:
    text = (TASKS_DIR / "wood.toml").read_text().replace('event = "mine_block"', 'event = "chop_tree"', 1)
    bad = tmp_path / "wood.toml"
    bad.write_text(text)
    with pytest.raises(TaskSpecError, match=r"wood\.toml: field `env`: rewards\[0\]\.event 'chop_tree'"):
        load_task_file(bad)
    bad.write_text(
        (TASKS_DIR / "wood.toml").read_text()
        + '\n[eval.hard]\nseeds = { start = 5000000, count = 10 }\noptions = { biomes = "forest" }\n'
    )
    with pytest.raises(TaskSpecError, match="biomes must be a non-empty list"):
        load_task_file(bad)


def test_goalbank_tasks_lists_minecraft_tasks_and_what_they_need() -> None:
    result = CliRunner().invoke(app, ["tasks", "--json"])
    assert result.exit_code == 0, result.output
    rows = {r["name"]: r for r in json.loads(result.output)}
    assert set(rows) >= PAPER_TASKS
    ob = rows["obsidian"]
    assert ob["family"] == "groot" and ob["also_runs_with"] == ["steve1"] and ob["extra"] == "minecraft"
    assert "MineStudio_GROOT" in ob["weights"]
    assert not ob["ready"] and any("engine" in m for m in ob["missing"])  # no engine on this machine


def test_goalbank_tasks_table_gives_each_shared_reason_once() -> None:
    """Every Minecraft task cannot run here for the same reason: one footnote, not 19 copies."""
    result = CliRunner().invoke(app, ["tasks"], terminal_width=200)
    assert result.exit_code == 0, result.output
    out = result.output
    assert out.count("the Minecraft simulator cannot run here") == 1
    assert out.count("groot needs goalbank[minecraft]") == 1
    footnote = next(line for line in out.splitlines() if "the Minecraft simulator cannot run here" in line)
    mark = footnote.split("]")[0] + "]"  # "[k]"
    obsidian = next(line for line in out.splitlines() if "obsidian" in line)
    assert f"no {mark}" in obsidian and "for task obsidian" not in out


def test_goalbank_tasks_fits_80_columns_one_line_per_task() -> None:
    result = CliRunner().invoke(app, ["tasks"], terminal_width=80)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    rows = json.loads(CliRunner().invoke(app, ["tasks", "--json"]).output)
    assert all(len(line) <= 80 for line in lines)
    for r in rows:  # every task on exactly one line of its own, its mark on that line
        (line,) = [ln for ln in lines if ln.split()[:1] == [r["name"]]]
        assert ("yes" in line) == r["ready"] and ("no [" in line) == (not r["ready"])


def test_goalbank_tasks_filters_by_family_and_readiness() -> None:
    def names(*args: str) -> set[str]:
        result = CliRunner().invoke(app, ["tasks", "--json", *args])
        assert result.exit_code == 0, result.output
        return {r["name"] for r in json.loads(result.output)}

    everything, babyai, ready = names(), names("--family", "babyai"), names("--ready")
    assert "pickup_yellow_key" in babyai and "obsidian" not in babyai and babyai < everything
    assert "obsidian" in names("--family", "steve1")  # a family that also runs the task
    assert "obsidian" not in ready and babyai <= ready  # no Minecraft engine here; BabyAI runs anywhere
    bad = run_cli("tasks", "--family", "nope")
    assert bad.returncode == 2 and "unknown adapter family 'nope'" in bad.stderr and "babyai" in bad.stderr
    assert "Traceback" not in bad.stderr and not bad.stdout
    wide = run_cli("tasks", "--wide", "--family", "babyai").stdout  # 200 columns: nothing wraps
    assert "fetch the golden key" in wide and "metric" in wide
