"""Task specs: a task is data (a TOML file), not code.

A spec names its policy family, initial prompt, metric, episode length, the seeds to train on
and the held-out in-distribution (`eval.id`) and out-of-distribution (`eval.ood`) scenario
sets. Example (the full reference is docs/tasks.md)::

    name = "pickup_blue_box"
    family = "babyai"
    description = "Pick up the blue box among distractors."
    metric = "success"              # or "return"
    max_steps = 64

    [prompt]
    text = "collect the blue cube"   # how a user would say it
    canonical = "pick up the blue box"

    [env]                            # options of the family's environment, for every split
    room_size = 8

    [train]
    seeds = { start = 0, count = 100000 }

    [eval.id]
    seeds = { start = 1000000, count = 1000 }

    [eval.ood]
    seeds = { start = 2000000, count = 1000 }
    options = { room_size = 12 }     # merged over [env]

    [tuning]                         # optional per-task defaults (goalbank.config.TuneConfig)
    lr = 1e-3

Shipped specs live in each family's `tasks/` folder; users add their own with `--tasks-dir`
or `GOALBANK_TASKS` (folders separated by ':'), and theirs take precedence.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from goalbank.bank.names import TASK_PATTERN
from goalbank.errors import GoalbankError, NotFoundError, TaskSpecError

_TOP_KEYS = {
    "name",
    "family",
    "description",
    "metric",
    "max_steps",
    "prompt",
    "env",
    "train",
    "eval",
    "tuning",
    "needs",
    "source",
    "ranking",
}
RANKINGS = ("reward", "human")


@dataclass(frozen=True)
class SeedRange:
    start: int
    count: int

    def seeds(self, n: int | None = None, offset: int = 0) -> list[int]:
        """The first `n` seeds after `offset` (wrapping never happens: asking past the end fails)."""
        n = self.count - offset if n is None else n
        if offset < 0 or n < 0 or offset + n > self.count:
            raise TaskSpecError(
                f"asked for seeds {offset}..{offset + n} of a range of {self.count}",
                hint="use fewer episodes, or enlarge the seed range in the task spec",
            )
        return list(range(self.start + offset, self.start + offset + n))

    def overlaps(self, other: SeedRange) -> bool:
        return self.start < other.start + other.count and other.start < self.start + self.count


@dataclass(frozen=True)
class Split:
    name: str
    seeds: SeedRange
    options: dict[str, Any]


@dataclass(frozen=True)
class TaskSpec:
    name: str
    family: str
    description: str
    metric: str
    max_steps: int
    prompt: dict[str, Any]
    canonical_prompt: str | None
    env: dict[str, Any]
    train: Split
    eval: dict[str, Split]
    tuning: dict[str, Any] = field(default_factory=dict)
    needs: tuple[str, ...] = ()
    source: str = ""
    path: str = ""
    ranking: str = "reward"  # "human": people rank the rollouts (e.g. Minecraft explore_climb)

    @property
    def validation(self) -> Split:
        """Goal-selection seeds carved from the end of the training range (the last tenth, at
        most 10,000), so choosing between goals never peeks at the reported eval seeds."""
        n = max(1, min(10_000, self.train.seeds.count // 10))
        start = self.train.seeds.start + self.train.seeds.count - n
        return Split("val", SeedRange(start, n), self.train.options)

    @property
    def rollout_seeds(self) -> SeedRange:
        """Training seeds left for rollouts once the validation seeds are set aside."""
        return SeedRange(self.train.seeds.start, self.train.seeds.count - self.validation.seeds.count)

    def split(self, name: str) -> Split:
        if name == "train":
            return self.train
        if name == "val":
            return self.validation
        if name not in self.eval:
            raise NotFoundError(
                f"task {self.name} has no split {name!r}", hint=f"splits: train, {', '.join(self.eval)}"
            )
        return self.eval[name]

    def to_dict(self) -> dict[str, Any]:
        def sp(s: Split) -> dict[str, Any]:
            return {"seeds": {"start": s.seeds.start, "count": s.seeds.count}, "options": s.options}

        return {
            "name": self.name,
            "family": self.family,
            "description": self.description,
            "metric": self.metric,
            "max_steps": self.max_steps,
            "prompt": self.prompt,
            "canonical_prompt": self.canonical_prompt,
            "env": self.env,
            "train": sp(self.train),
            "eval": {k: sp(v) for k, v in self.eval.items()},
            "tuning": self.tuning,
            "needs": list(self.needs),
            "source": self.source,
            "path": self.path,
            "ranking": self.ranking,
        }


def spec_from_dict(d: dict[str, Any]) -> TaskSpec:
    """Rebuild a spec recorded with a goal (TaskSpec.to_dict), so evaluation needs no files."""

    def sp(name: str, x: dict[str, Any]) -> Split:
        return Split(
            name, SeedRange(int(x["seeds"]["start"]), int(x["seeds"]["count"])), dict(x.get("options", {}))
        )

    try:
        return TaskSpec(
            name=d["name"],
            family=d["family"],
            description=d.get("description", ""),
            metric=d["metric"],
            max_steps=int(d["max_steps"]),
            prompt=dict(d["prompt"]),
            canonical_prompt=d.get("canonical_prompt"),
            env=dict(d.get("env", {})),
            train=sp("train", d["train"]),
            eval={k: sp(k, v) for k, v in d["eval"].items()},
            tuning=dict(d.get("tuning", {})),
            needs=tuple(d.get("needs", ())),
            source=d.get("source", ""),
            path=d.get("path", ""),
            ranking=d.get("ranking", "reward"),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise TaskSpecError(
            f"the recorded task spec is incomplete ({e})",
            hint="re-tune the task, or pass its spec with --tasks-dir",
        ) from e


class _Checker:
    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, field_name: str, problem: str, fix: str) -> TaskSpecError:
        return TaskSpecError(f"{self.path}: field `{field_name}`: {problem}", hint=fix)

    def get(
        self,
        d: dict[str, Any],
        key: str,
        typ: type | tuple[type, ...],
        where: str,
        fix: str,
        default: Any = ...,
    ) -> Any:
        if key not in d:
            if default is ...:
                raise self.fail(where + key, "is missing", fix)
            return default
        v = d[key]
        if not isinstance(v, typ) or (typ is int and isinstance(v, bool)):
            names = typ.__name__ if isinstance(typ, type) else " or ".join(t.__name__ for t in typ)
            raise self.fail(where + key, f"must be {names}, got {type(v).__name__} {v!r}", fix)
        return v

    def split(self, d: Any, where: str) -> Split:
        if not isinstance(d, dict):
            raise self.fail(where, "must be a table", f"write it as [{where}] with a `seeds` entry")
        unknown = set(d) - {"seeds", "options"}
        if unknown:
            raise self.fail(
                f"{where}.{sorted(unknown)[0]}", "is not a known field", "allowed: seeds, options"
            )
        seeds = self.get(d, "seeds", dict, f"{where}.", "e.g. seeds = { start = 0, count = 1000 }")
        start = self.get(seeds, "start", int, f"{where}.seeds.", "a non-negative integer")
        count = self.get(seeds, "count", int, f"{where}.seeds.", "a positive integer")
        if start < 0 or count <= 0:
            raise self.fail(
                f"{where}.seeds", f"start {start} / count {count} out of range", "start >= 0 and count > 0"
            )
        options = self.get(d, "options", dict, f"{where}.", "a table of environment options", default={})
        return Split(where.split(".")[-1], SeedRange(start, count), options)


def _read_toml(text: str, path: Path, c: _Checker) -> dict[str, Any]:
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise TaskSpecError(f"{path}: not valid TOML ({e})", hint="check the syntax near that line") from e
    unknown = set(d) - _TOP_KEYS
    if unknown:
        raise c.fail(
            sorted(unknown)[0], "is not a known field", f"allowed top-level fields: {', '.join(sorted(_TOP_KEYS))}"
        )
    return d


def _task_name(d: dict[str, Any], path: Path, c: _Checker) -> str:
    name = c.get(d, "name", str, "", 'give the task a short name, e.g. name = "obsidian"')
    if not TASK_PATTERN.fullmatch(name) or ".." in name:
        raise c.fail(
            "name", f"{name!r} is not a valid task name", "use a-z, 0-9, '_', '.', '-' (e.g. pickup_red_ball)"
        )
    if path.suffix == ".toml" and path.stem != name:
        raise c.fail("name", f"{name!r} differs from the file name {path.name!r}", f"rename the file to {name}.toml")
    return name


def _prompt_record(d: dict[str, Any], path: Path, c: _Checker) -> tuple[dict[str, Any], str | None]:
    """The prompt record and the canonical phrase.

    A task may carry both an instruction (STEVE-1, VLAs) and a reference video (GROOT); each
    adapter takes the kind it is conditioned on. A bare video file name is resolved by the
    adapter (e.g. from a folder of reference videos the user downloaded)."""
    prompt = c.get(d, "prompt", dict, "", '[prompt] with text = "..." (or video = "path")')
    video_path = None
    if "video" in prompt:
        video = Path(c.get(prompt, "video", str, "prompt.", "a path to the reference video"))
        video_path = str(video if video.is_absolute() else path.parent / video)
    if "text" in prompt:
        rec: dict[str, Any] = {"kind": "text", "text": c.get(prompt, "text", str, "prompt.", "a string")}
        if video_path is not None:
            rec["video"] = video_path
    elif video_path is not None:
        rec = {"kind": "video", "path": video_path, "video": video_path}
    else:
        raise c.fail("prompt", "needs `text` or `video`", 'e.g. text = "collect the blue cube"')
    unknown = set(prompt) - {"text", "video", "canonical", "paraphrases"}
    if unknown:
        raise c.fail(
            f"prompt.{sorted(unknown)[0]}", "is not a known field", "allowed: text, video, canonical, paraphrases"
        )
    canonical = c.get(prompt, "canonical", str, "prompt.", "the training-grammar phrase, if known", default=None)
    paraphrases = c.get(prompt, "paraphrases", list, "prompt.", 'a list of strings, e.g. ["grab the gold key"]',
                        default=[])
    if not all(isinstance(x, str) and x.strip() for x in paraphrases):
        raise c.fail("prompt.paraphrases", "must hold non-empty strings", 'e.g. paraphrases = ["grab the gold key"]')
    if paraphrases:
        rec["paraphrases"] = list(paraphrases)
    return rec, canonical


def _seed_splits(d: dict[str, Any], c: _Checker) -> tuple[Split, dict[str, Split]]:
    """The training split and the held-out splits, with pairwise-disjoint seed ranges."""
    train = c.split(d.get("train"), "train")
    ev = c.get(d, "eval", dict, "", "[eval.id] and [eval.ood] tables with seeds")
    if "id" not in ev:
        raise c.fail("eval.id", "is missing", "add [eval.id] with held-out in-distribution seeds")
    splits = {k: c.split(v, f"eval.{k}") for k, v in ev.items()}
    named = [("train", train.seeds), *((f"eval.{k}", s.seeds) for k, s in splits.items())]
    for i, (na, a) in enumerate(named):
        for nb, b in named[i + 1 :]:
            if a.overlaps(b):
                raise c.fail(f"{nb}.seeds", f"overlaps the seeds of {na}",
                             "evaluation seeds must be disjoint from training seeds and from each other")
    return train, splits


def _tuning_table(d: dict[str, Any], c: _Checker) -> dict[str, Any]:
    from goalbank.config import RENAMED_OPTIONS, TuneConfig

    tuning = c.get(d, "tuning", dict, "", "a table of tuner defaults", default={})
    bad = sorted(set(tuning) - TuneConfig.field_names())
    if bad:
        renamed = RENAMED_OPTIONS.get(bad[0])
        if renamed:
            raise c.fail(f"tuning.{bad[0]}", f"was renamed to `{renamed}`", f"write {renamed} = ... instead")
        raise c.fail(f"tuning.{bad[0]}", "is not a tuner option",
                     f"allowed: {', '.join(sorted(TuneConfig.field_names()))}")
    return tuning


def parse_task(text: str, path: Path) -> TaskSpec:
    """Validate one spec; every error names the file, the field and the fix."""
    c = _Checker(path)
    d = _read_toml(text, path, c)
    name = _task_name(d, path, c)
    family = c.get(d, "family", str, "", 'name the adapter family, e.g. family = "babyai" (see `goalbank adapters`)')
    metric = c.get(d, "metric", str, "", 'metric = "success" or "return"')
    if metric not in ("success", "return"):
        raise c.fail("metric", f"must be 'success' or 'return', got {metric!r}", 'metric = "success"')
    max_steps = c.get(d, "max_steps", int, "", "the episode step limit, e.g. max_steps = 64")
    if max_steps <= 0:
        raise c.fail("max_steps", f"must be positive, got {max_steps}", "e.g. max_steps = 64")
    prompt, canonical = _prompt_record(d, path, c)
    train, splits = _seed_splits(d, c)
    ranking = c.get(d, "ranking", str, "", 'ranking = "reward" (default) or "human"', default="reward")
    if ranking not in RANKINGS:
        raise c.fail("ranking", f"must be one of {', '.join(RANKINGS)}, got {ranking!r}", 'ranking = "reward"')
    return TaskSpec(
        name=name,
        family=family,
        description=c.get(d, "description", str, "", "one line", default=""),
        metric=metric,
        max_steps=max_steps,
        prompt=prompt,
        canonical_prompt=canonical,
        env=c.get(d, "env", dict, "", "a table of environment options", default={}),
        train=train,
        eval=splits,
        tuning=_tuning_table(d, c),
        needs=tuple(c.get(d, "needs", list, "", "a list of strings", default=[])),
        source=c.get(d, "source", str, "", "where it came from", default=""),
        path=str(path),
        ranking=ranking,
    )


def _family_of(spec: TaskSpec) -> Any:
    from goalbank.registry import get_family

    try:
        return get_family(spec.family)
    except GoalbankError as e:  # unknown, or a plug-in that failed to load
        raise TaskSpecError(f"{spec.path}: field `family`: {e.message}", hint=e.hint) from None


def check_with_family(spec: TaskSpec) -> TaskSpec:
    """Check the environment options with the family's `validate_env` (torch- and
    simulator-free by contract, so reading a spec stays cheap).

    Every split runs with [env] merged under its own options, so those merged tables are what
    is checked; a problem the [env] table has on its own is reported at `env`, the rest at the
    split's options (an [env] value every split overrides is never used, so never wrong)."""
    check = _family_of(spec).load("validate_env")
    if check is None:
        return spec
    own_problems = set(check(spec.env))
    splits = [("train", spec.train), *((f"eval.{k}", s) for k, s in spec.eval.items())]
    for where, split in splits:
        problems = check({**spec.env, **split.options})
        if problems:
            field_name = "env" if problems[0] in own_problems else f"{where}.options"
            raise TaskSpecError(
                f"{spec.path}: field `{field_name}`: {problems[0]}",
                hint=f"the {spec.family} environment's keys, with their types and ranges: docs/env-options.md",
            )
    return spec


def with_family(spec: TaskSpec, family: str | None) -> TaskSpec:
    """The same task run by another policy family that acts in the same environment (a
    Minecraft task written for GROOT, tuned for STEVE-1)."""
    if family is None or family == spec.family:
        return spec
    from dataclasses import replace

    from goalbank.registry import get_family

    theirs, ours = get_family(family), get_family(spec.family)
    if theirs.env != ours.env:
        raise TaskSpecError(
            f"task {spec.name} runs in the {spec.family!r} environment; adapter {family!r} acts in another one",
            hint=f"pick an adapter that shares {ours.env} (see `goalbank adapters`)",
        )
    return replace(spec, family=family)


def read_task_file(path: str | os.PathLike[str]) -> TaskSpec:
    """A spec as written, validated on its own; its family has not checked its options yet
    (for listings that must show a task even when its family's plug-in is broken)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise TaskSpecError(f"{p}: cannot read task spec ({e.strerror})", hint="check the path") from e
    return parse_task(text, p)


def load_task_file(path: str | os.PathLike[str]) -> TaskSpec:
    """A spec, fully validated: on its own, then its environment options by its family."""
    return check_with_family(read_task_file(path))


def task_dirs(extra: list[str | os.PathLike[str]] | None = None) -> list[Path]:
    """User folders first (they override), then every family's shipped tasks (each folder once:
    families that share an environment share its specs)."""
    from goalbank.registry import families

    dirs = [Path(x) for x in (extra or [])]
    dirs += [Path(x) for x in os.environ.get("GOALBANK_TASKS", "").split(os.pathsep) if x]
    dirs += [d for f in families().values() if (d := f.tasks_dir()) is not None]
    return list(dict.fromkeys(dirs))


def available_tasks(extra: list[str | os.PathLike[str]] | None = None) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for d in task_dirs(extra):
        if not d.is_dir():
            raise TaskSpecError(f"task folder {d} does not exist", hint="check --tasks-dir / GOALBANK_TASKS")
        for p in sorted(d.glob("*.toml")):
            found.setdefault(p.stem, p)
    return found


def load_task(name_or_path: str, extra: list[str | os.PathLike[str]] | None = None) -> TaskSpec:
    """A task by name (searching the task folders) or by path to a .toml file."""
    if name_or_path.endswith(".toml") or os.sep in name_or_path:
        return load_task_file(name_or_path)
    tasks = available_tasks(extra)
    if name_or_path not in tasks:
        raise NotFoundError(
            f"unknown task {name_or_path!r}",
            hint=f"available tasks: {', '.join(sorted(tasks)) or 'none'} (see `goalbank tasks`); "
            "add your own with --tasks-dir",
        )
    return load_task_file(tasks[name_or_path])
