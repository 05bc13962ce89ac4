"""Task specs: shipped ones load; every validation error names the file, field and fix."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from goalbank.errors import NotFoundError, TaskSpecError
from goalbank.tasks import available_tasks, load_task, load_task_file
from tests.conftest import run_cli

GOOD = """
name = "{name}"
family = "toy"
metric = "success"
max_steps = 20
[prompt]
text = "go right"
[env]
length = 9
[train]
seeds = {{ start = 0, count = 100 }}
[eval.id]
seeds = {{ start = 1000, count = 100 }}
[eval.ood]
seeds = {{ start = 2000, count = 100 }}
options = {{ length = 13 }}
"""


def _write(tmp_path: Path, text: str, name: str = "mytask") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def test_every_shipped_task_loads() -> None:
    tasks = available_tasks()
    assert "toy_right" in tasks
    for name, path in tasks.items():
        spec = load_task_file(path)
        assert spec.name == name and "id" in spec.eval and spec.max_steps > 0


def test_spec_fields(tmp_path: Path) -> None:
    spec = load_task_file(_write(tmp_path, GOOD.format(name="mytask")))
    assert spec.prompt == {"kind": "text", "text": "go right"}
    assert spec.split("ood").options == {"length": 13} and spec.env == {"length": 9}
    assert spec.split("id").seeds.seeds(3) == [1000, 1001, 1002]
    with pytest.raises(TaskSpecError, match="asked for seeds"):
        spec.split("id").seeds.seeds(101)


@pytest.mark.parametrize(
    ("edit", "field", "fix"),
    [
        (lambda t: t.replace('metric = "success"', 'metric = "accuracy"'), "metric", 'metric = "success"'),
        (lambda t: t.replace("max_steps = 20\n", ""), "max_steps", "episode step limit"),
        (lambda t: t.replace("max_steps = 20", 'max_steps = "20"'), "max_steps", "episode step limit"),
        (lambda t: t.replace('family = "toy"', 'family = "nope"'), "family", "registered adapters"),
        (lambda t: t.replace("start = 2000", "start = 50"), "eval.ood.seeds", "disjoint"),
        (lambda t: t.replace("length = 13", "lenght = 13"), "eval.ood.options", "docs/env-options.md"),
        (lambda t: t.replace("length = 9", "length = 1"), "env", "docs/env-options.md"),
        (lambda t: t.replace("length = 9", 'length = "9"'), "env", "docs/env-options.md"),
        (lambda t: t + "\n[tuning]\nlearning_rate = 1\n", "tuning.learning_rate", "allowed:"),
        (lambda t: "colour = 1\n" + t, "colour", "allowed top-level"),
        (lambda t: t.replace('text = "go right"', 'txt = "go right"'), "prompt", "text"),
        (lambda t: t.replace("[eval.id]", "[eval.held]"), "eval.id", "held-out"),
    ],
)
def test_validation_errors_name_file_field_and_fix(tmp_path: Path, edit, field: str, fix: str) -> None:
    p = _write(tmp_path, edit(GOOD.format(name="mytask")))
    with pytest.raises(TaskSpecError) as e:
        load_task_file(p)
    assert str(p) in e.value.message and f"`{field}`" in e.value.message, e.value.message
    assert fix in (e.value.hint or ""), e.value.hint


def test_bad_toml_and_wrong_file_name(tmp_path: Path) -> None:
    with pytest.raises(TaskSpecError, match="not valid TOML"):
        load_task_file(_write(tmp_path, "name = [unclosed"))
    with pytest.raises(TaskSpecError, match="differs from the file name"):
        load_task_file(_write(tmp_path, GOOD.format(name="other"), name="mytask"))


def test_user_folder_adds_and_overrides_tasks(tmp_path: Path, monkeypatch) -> None:
    _write(tmp_path, GOOD.format(name="mytask"))
    _write(tmp_path, GOOD.format(name="toy_right").replace("go right", "go left"), name="toy_right")
    assert load_task("mytask", [tmp_path]).name == "mytask"
    assert load_task("toy_right", [tmp_path]).prompt["text"] == "go left"
    assert load_task("toy_right").prompt["text"] == "head east"
    monkeypatch.setenv("GOALBANK_TASKS", str(tmp_path))
    assert "mytask" in available_tasks()
    with pytest.raises(NotFoundError, match="unknown task 'zzz'") as e:
        load_task("zzz")
    assert "toy_right" in e.value.hint


def test_cli_tasks_and_adapters_json(tmp_path: Path) -> None:
    _write(tmp_path, GOOD.format(name="mytask"))
    r = run_cli("tasks", "--json", "--tasks-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = {t["name"]: t for t in json.loads(r.stdout)}
    assert rows["mytask"]["family"] == "toy" and rows["toy_right"]["ready"] is True
    r = run_cli("adapters", "--json")
    assert {"name": "toy"}.items() <= next(a for a in json.loads(r.stdout) if a["name"] == "toy").items()
    bad = _write(
        tmp_path, GOOD.format(name="broken").replace('metric = "success"', "metric = 3"), name="broken"
    )
    r = run_cli("tasks", "--tasks-dir", str(tmp_path))
    assert r.returncode == 2 and str(bad) in r.stderr and "`metric`" in r.stderr


BABYAI = """
name = "{name}"
family = "babyai"
metric = "success"
max_steps = 64
[prompt]
text = "pick up the blue box"
[env]
color = "blue"
[train]
seeds = {{ start = 0, count = 100 }}
options = {{ room_size = 8, num_dists = 8 }}
[eval.id]
seeds = {{ start = 1000, count = 100 }}
[eval.ood]
seeds = {{ start = 2000, count = 100 }}
options = {{ room_size = {room}, num_dists = {dists} }}
"""


def test_babyai_options_are_checked_without_minigrid(tmp_path: Path) -> None:
    """The distractor count is bounded by the room (minigrid would search for a layout forever)."""
    ok = _write(tmp_path, BABYAI.format(name="crowded", room=10, dists=12), name="crowded")
    assert load_task_file(ok).split("ood").options == {"room_size": 10, "num_dists": 12}
    for room, dists, problem in [
        (6, 12, "too many for room_size 6"),
        (10, -1, "at least 0"),
        (8, 21, "at most 20"),
    ]:
        p = _write(tmp_path, BABYAI.format(name="crowded", room=room, dists=dists), name="crowded")
        with pytest.raises(TaskSpecError, match=problem) as e:
            load_task_file(p)
        assert "`eval.ood.options`" in e.value.message


def test_env_option_schemas_match_the_environments() -> None:
    """One place documents each option (type, range, default): it must agree with the env."""
    import inspect

    from goalbank.adapters.babyai import task_options as babyai_options
    from goalbank.adapters.option_schema import describe_options
    from goalbank.adapters.toy import task_options as toy_options
    from goalbank.adapters.toy.env import Corridor

    defaults = {k: p.default for k, p in inspect.signature(Corridor).parameters.items()}
    assert defaults == {k: o.default for k, o in toy_options.OPTIONS.items()}
    for schema in (toy_options.OPTIONS, babyai_options.OPTIONS):
        text = describe_options(schema)
        assert all(f"{key}: {option.kind.__name__}" in text for key, option in schema.items())
    pytest.importorskip("minigrid")
    from goalbank.adapters.babyai.env import COLOR_NAMES, TargetLevel

    assert tuple(COLOR_NAMES) == babyai_options.COLORS
    params = inspect.signature(TargetLevel).parameters
    for key, option in babyai_options.OPTIONS.items():
        if key != "max_steps":  # the task's max_steps, set by env_factory
            assert params[key].default == option.default, key


def test_env_options_page_lists_every_key_of_every_schema(tmp_path: Path) -> None:
    """docs/env-options.md is where an invalid key's error points: it must list every key as the schema says."""
    from goalbank.adapters.babyai import task_options as babyai_options
    from goalbank.adapters.lerobot_envs import spec as lerobot_spec
    from goalbank.adapters.minecraft import spec as minecraft_spec
    from goalbank.adapters.toy import task_options as toy_options

    page = (Path(__file__).resolve().parents[1] / "docs" / "env-options.md").read_text()
    for schema in (babyai_options.OPTIONS, toy_options.OPTIONS):
        for key, option in schema.items():
            assert f"| `{key}` | {option.describe()} |" in page, key
    assert set(minecraft_spec.MEANINGS) == set(minecraft_spec.OPTIONS)  # every checked key has its meaning
    for key, meaning in minecraft_spec.MEANINGS.items():
        assert f"| `{key}` | {meaning} |" in page, key
    for key, (typ, suites, meaning) in lerobot_spec.OPTIONS.items():
        (row,) = [line for line in page.splitlines() if line.startswith(f"| `{key}` |")]
        which = "all" if suites == lerobot_spec.SUITES else "LIBERO" if suites == lerobot_spec.LIBERO_SUITES else suites[0]
        assert f"| {typ.__name__} | {which}" in row and meaning in row, key
    bad = _write(tmp_path, BABYAI.format(name="crowded", room=8, dists=30), name="crowded")
    with pytest.raises(TaskSpecError, match="num_dists") as e:
        load_task_file(bad)
    assert "docs/env-options.md" in e.value.hint and "babyai" in e.value.hint


def test_two_minecraft_rewards_with_one_default_identity_are_refused() -> None:
    """MineStudio caps payments per identity; the check uses the env's own default (event and
    objects), so two rewards it would merge are refused before any engine starts."""
    from goalbank.adapters.minecraft.spec import validate_options

    reward = {"event": "mine_block", "objects": ["obsidian"], "reward": 1.0, "max_reward_times": 1}
    problems = validate_options({"rewards": [reward, {**reward, "reward": 2.0}]})
    assert any("distinct `identity`" in p for p in problems), problems
    assert validate_options({"rewards": [{**reward, "identity": "a"}, {**reward, "identity": "b"}]}) == []
    assert validate_options({"rewards": [reward, {**reward, "objects": ["dirt"]}]}) == []
