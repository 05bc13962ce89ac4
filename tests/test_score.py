"""`goalbank score`: phrasings scored on held-out seeds, paired with the prompt, nothing stored."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from goalbank.cli.score_commands import score_table
from rich.console import Console

from goalbank.evaluate import evaluate_goal
from goalbank.phrase_scores import phrases_to_score, score_phrases
from goalbank.registry import get_family
from goalbank.tasks import load_task
from tests.conftest import run_cli


def test_score_pairs_every_phrase_with_the_prompt_on_the_tune_seeds(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")  # for --plot
    r = run_cli("score", "toy_right", "go right", "head west", "--episodes", "150", "--json",
                "--plot", str(tmp_path / "s.png"), bank=tmp_path / "bank")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    rows = {(s["text"], s["split"]): s for s in out["scores"]}
    assert [s["label"] for s in out["scores"][::2]] == ["prompt", "canonical", "phrase", "phrase"]
    assert rows["head east", "id"]["diff_vs_prompt"] is None  # the baseline of every difference
    # "right" and "go right" are the same goal to the toy encoder: on paired seeds, the same score
    assert rows["right", "id"]["estimate"] == rows["go right", "id"]["estimate"]
    d = rows["head west", "id"]["diff_vs_prompt"]
    assert d["method"] == "paired_t" and d["n"] == 150 and d["hi"] < 0  # the wrong direction loses
    # the same numbers as the tune's held-out evaluation of that goal (same seeds, same salt)
    spec = load_task("toy_right")
    adapter = get_family("toy").build_adapter(spec)
    direct = evaluate_goal(adapter, spec, adapter.initial_goal(spec.prompt), "id", 150).values.mean()
    assert abs(rows["head east", "id"]["estimate"]["mean"] - direct) < 1e-12
    assert (tmp_path / "s.png").stat().st_size > 0 and not (tmp_path / "bank").exists()  # nothing stored


def test_score_choices_and_bad_input() -> None:
    spec = load_task("pickup_yellow_key")
    assert phrases_to_score(spec, [], canonical=False) == [("prompt", "fetch the golden key")]
    both = phrases_to_score(spec, ["pick up the yellow key", "x"], paraphrases=True)
    assert [label for label, _ in both] == ["prompt", "canonical", "paraphrase", "paraphrase", "phrase"]  # no repeats
    for args, words in ((["--episodes", "0"], "--episodes must be positive"), ([], "unknown task"),
                        (["--envs", "0"], "--envs must be at least 1")):
        task = "toy_right" if args else "no_such_task"
        r = run_cli("score", task, *args)
        assert r.returncode != 0 and words in r.stderr and "Traceback" not in r.stderr and not r.stdout


def test_score_table_fits_80_columns_without_splitting_a_number() -> None:
    spec = load_task("toy_right")
    adapter = get_family("toy").build_adapter(spec)
    texts = ["a much longer phrasing " * 3, "go [/] right [red]"]  # markup in a phrase is text, not style
    scores = score_phrases(spec, adapter, phrases_to_score(spec, texts), 40, envs=8)
    console = Console(width=80, record=True, file=open(os.devnull, "w"))  # noqa: SIM115 (closed with the console)
    console.print(score_table(scores, 40))
    text = console.export_text()
    assert all(len(line) <= 80 for line in text.splitlines())
    for s in scores:  # each CI whole on one line
        assert f"{s.estimate.mean:.3f} [{s.estimate.lo:.3f}, {s.estimate.hi:.3f}]" in text
    assert "go [/]" in text and "[red]" in text  # printed, not parsed (the column may fold it)
