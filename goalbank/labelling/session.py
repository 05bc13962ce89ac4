"""Building a labelling session from a run folder that awaits labels (`goalbank tune` of a
people-ranked task writes one: its rollouts, `to_label.jsonl` and `task.json`)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from goalbank.errors import GoalbankError
from goalbank.labelling.app import Item, LabelSession
from goalbank.labelling.media import write_frames
from goalbank.labelling.store import LabelStore

LABELS = "labels.jsonl"


class LazyAdapter:
    """The policy, built only if an episode must be replayed to be seen: a run whose records
    hold camera frames (Minecraft, LeRobot) never loads its weights to be labelled."""

    def __init__(self, build: Callable[[], Any]) -> None:
        self.build, self.built = build, None

    def __getattr__(self, name: str) -> Any:
        if self.built is None:
            self.built = self.build()
        return getattr(self.built, name)


def run_spec(run_dir: Path, task: str):  # -> TaskSpec
    from goalbank.tasks import load_task, spec_from_dict

    recorded = run_dir / "task.json"
    return spec_from_dict(json.loads(recorded.read_text())) if recorded.exists() else load_task(task)


def session_for_run(run_dir: Path, advance: Callable[[int], None] | None = None) -> LabelSession:
    """Every rollout of the run, its frames written once under `label-media/`; labels go to
    `labels.jsonl` beside them (what `goalbank tune TASK --labels` reads)."""
    from goalbank.records import RolloutSet
    from goalbank.registry import get_family

    rollouts = RolloutSet(run_dir / "rollouts")
    if not (run_dir / "rollouts" / "manifest.json").exists():
        raise GoalbankError(f"{run_dir} holds no rollouts to label",
                            hint="run `goalbank tune TASK` for a people-ranked task first: it prints the run folder")
    manifest = rollouts.manifest()
    spec = run_spec(run_dir, manifest["task"])
    adapter = LazyAdapter(lambda: get_family(spec.family).build_adapter(spec, manifest.get("adapter_options", {})))
    items = {}
    for traj in rollouts.load():
        folder = run_dir / "label-media" / traj.id
        items[traj.id] = Item(traj.id, folder, write_frames(traj, folder, spec, adapter))
        if advance:
            advance(1)
    return LabelSession(spec.name, items, LabelStore(run_dir / LABELS))
