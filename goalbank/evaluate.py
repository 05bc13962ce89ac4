"""Evaluation: goals on held-out scenario sets, paired seeds, and the regression gate.

A split's episodes are identified by (seed, salt="eval"), the action-sampling RNG included,
so the same goal on the same policy and environment gives the same per-episode results,
and two goals are compared episode by episode. Tuning records each split's per-episode
results with the goal; `evaluate_bank` re-runs them and compares, episode by episode:

* identical results: `ok`;
* a paired difference whose 95% CI lies below zero: `regressed` (above: `improved`);
* anything else: `ok`, with the number of changed episodes reported (drift to look at).

Before a single rollout every goal is integrity-checked, and its recorded policy fingerprint
and shape are compared with the live adapter (a mismatch is an error unless overridden).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.progress import Progress

from goalbank.errors import GoalbankError, IncompatibleGoalError
from goalbank.pools.run_pools import leased_pool
from goalbank.progress import bar
from goalbank.protocol import PolicyAdapter
from goalbank.rollout import Outcome, collect
from goalbank.stats import Estimate, mean_ci, paired_diff_ci, paired_test, relative_improvement
from goalbank.tasks import TaskSpec, spec_from_dict

EVAL_SALT = "eval"


def encode_values(values: np.ndarray, metric: str) -> str | list[float]:
    """Per-episode results, compactly: '0110...' for success, a float list for returns."""
    if metric == "success":
        return "".join("1" if v else "0" for v in values)
    return [round(float(v), 6) for v in values]


def decode_values(record: dict[str, Any]) -> np.ndarray | None:
    ep = record.get("episodes")
    if ep is None:
        return None
    if isinstance(ep, str):
        return np.array([c == "1" for c in ep], dtype=float)
    return np.asarray(ep, dtype=float)


@dataclass
class SplitResult:
    """Per-episode values (success as 0/1, or return) and their summary."""

    split: str
    seeds: list[int]
    values: np.ndarray
    estimate: Estimate
    seed_set: str
    lengths: np.ndarray
    metric: str = "success"

    @classmethod
    def from_record(cls, split: str, record: dict[str, Any]) -> SplitResult:
        """A result rebuilt from what `metric_record` stored (per-episode values included), so a
        resumed run reuses a finished evaluation instead of running it again."""
        values = decode_values(record)
        if values is None:
            raise GoalbankError(f"the {split} record holds no per-episode results")
        n, start = len(values), int(record["seed_start"])
        return cls(split=split, seeds=list(range(start, start + n)), values=values, estimate=mean_ci(values),
                   seed_set=record["seed_set"], lengths=np.full(n, float(record.get("mean_length", 0.0))),
                   metric=record.get("metric", "success"))

    def metric_record(self) -> dict[str, Any]:
        """What the bank stores for this split (per-episode results included, for paired re-checks)."""
        e = self.estimate
        return {
            "mean": e.mean,
            "lo": e.lo,
            "hi": e.hi,
            "n": e.n,
            "ci": 0.95,
            "method": e.method,
            "seed_set": self.seed_set,
            "seed_start": self.seeds[0],
            "salt": EVAL_SALT,
            "metric": self.metric,
            "mean_length": float(self.lengths.mean()),
            "episodes": encode_values(self.values, self.metric),
        }


def seed_set_id(spec: TaskSpec, split: str, n: int, offset: int = 0) -> str:
    s = spec.split(split)
    return f"{spec.name}/{split}/{s.seeds.start + offset}+{n}/{EVAL_SALT}"


def same_first_seed(recorded: str | None, current: str) -> bool:
    """Whether two seed sets start at the same seed with the same salt (so their first episodes
    pair one to one, whatever their lengths). An unrecorded set is taken as today's."""
    if recorded is None:
        return True
    a, b = recorded.split("/"), current.split("/")
    if len(a) != 4 or len(b) != 4:
        return recorded == current
    return a[:2] == b[:2] and a[3] == b[3] and a[2].split("+")[0] == b[2].split("+")[0]


def outcome_values(spec: TaskSpec, outcomes: list[Outcome]) -> np.ndarray:
    if spec.metric == "success":
        return np.array([float(o.success) for o in outcomes])
    return np.array([o.ret for o in outcomes])


def evaluate_goal(
    adapter: PolicyAdapter,
    spec: TaskSpec,
    goal: torch.Tensor,
    split: str,
    episodes: int,
    *,
    envs: int = 32,
    workers: int = 0,
    pool: str = "process",
    progress: Progress | None = None,
    label: str = "",
    offset: int = 0,
    pools: Any = None,
) -> SplitResult:
    """The goal on `episodes` seeds of `split` from `offset` (salt "eval": paired across goals).

    With `pools` (a goalbank.pools.run_pools.RunPools) the run's open pool is used and left
    open; otherwise a pool is built for this call and closed after it."""
    seeds = spec.split(split).seeds.seeds(episodes, offset=offset)
    lease = leased_pool(pools, spec, split, adapter, min(envs, len(seeds)), workers, pool)
    with lease as env_pool, bar(progress, f"eval {label or spec.name} [{split}]", len(seeds)) as advance:
        _, outcomes = collect(
            adapter,
            env_pool,
            goal,
            seeds,
            max_steps=spec.max_steps,
            scenario=split,
            goal_ref=label,
            salt=EVAL_SALT,
            record=False,
            progress=advance,
        )
    values = outcome_values(spec, outcomes)
    return SplitResult(
        split=split,
        seeds=seeds,
        values=values,
        estimate=mean_ci(values),
        seed_set=seed_set_id(spec, split, episodes, offset),
        lengths=np.array([o.length for o in outcomes], dtype=float),
        metric=spec.metric,
    )


# ----------------------------------------------------------------------------- the gate


@dataclass
class SplitVerdict:
    split: str
    estimate: Estimate
    recorded: dict[str, Any] | None
    verdict: str  # ok | regressed | improved | unrecorded
    diff: Estimate | None = None
    p: float | None = None
    changed_episodes: int | None = None
    comparison: str = ""  # "paired" | "paired-prefix" (the first `paired_episodes`) | "ci-overlap" | ""
    paired_episodes: int | None = None
    baseline: Estimate | None = None
    baseline_diff: Estimate | None = None
    relative_improvement: float | None = None
    canonical: Estimate | None = None  # with a baseline: the spec's canonical phrase, same seeds
    canonical_diff: Estimate | None = None

    def to_dict(self) -> dict[str, Any]:
        rec = {k: v for k, v in (self.recorded or {}).items() if k != "episodes"} if self.recorded else None
        return {
            "split": self.split,
            "estimate": self.estimate.to_dict(),
            "recorded": rec,
            "verdict": self.verdict,
            "diff_vs_recorded": self.diff.to_dict() if self.diff else None,
            "p": self.p,
            "changed_episodes": self.changed_episodes,
            "comparison": self.comparison,
            "paired_episodes": self.paired_episodes,
            "baseline": self.baseline.to_dict() if self.baseline else None,
            "diff_vs_baseline": self.baseline_diff.to_dict() if self.baseline_diff else None,
            "relative_improvement": self.relative_improvement,
            "canonical": self.canonical.to_dict() if self.canonical else None,
            "diff_vs_canonical": self.canonical_diff.to_dict() if self.canonical_diff else None,
        }


@dataclass
class TaskEval:
    task: str
    ref: str
    status: str  # "ok" (evaluated) | "error" (a check failed before rollouts, or evaluation failed)
    error: str | None = None
    hint: str | None = None
    adapter: str | None = None
    splits: list[SplitVerdict] = field(default_factory=list)
    signature: dict[str, Any] | None = None  # with trusted keys: the version's signature status

    @property
    def failed(self) -> bool:
        unsigned = self.signature is not None and self.signature["status"] != "signed"
        return self.status != "ok" or unsigned or any(s.verdict == "regressed" for s in self.splits)

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "ref": self.ref,
            "status": self.status,
            "error": self.error,
            "hint": self.hint,
            "adapter": self.adapter,
            "failed": self.failed,
            "signature": self.signature,
            "splits": [s.to_dict() for s in self.splits],
        }


def compare(new: np.ndarray, estimate: Estimate, recorded: dict[str, Any] | None) -> dict[str, Any]:
    """Verdict for one split against what was recorded when the goal was stored.

    Episode i is the same seed with the same salt in both runs, so any two runs from the same
    first seed pair on their common first episodes (`eval --episodes N` against a recorded 1,000
    pairs on min(N, 1,000)); only without per-episode values do the CIs get compared instead."""
    if not recorded:
        return {"verdict": "unrecorded"}
    old = decode_values(recorded)
    if old is not None and len(old) and len(new):
        n_old, n_new = len(old), len(new)
        k = min(n_old, n_new)
        old, new = old[:k], new[:k]
        diff = paired_diff_ci(new, old)
        changed = int((old != new).sum())
        verdict = "ok" if changed == 0 else "regressed" if diff.hi < 0 else "improved" if diff.lo > 0 else "ok"
        return {
            "verdict": verdict,
            "changed_episodes": changed,
            "comparison": "paired" if n_old == n_new else "paired-prefix",
            "paired_episodes": k,
            "diff": diff,
            "p": 1.0 if changed == 0 else paired_test(new, old),
        }
    lo, hi = recorded.get("lo"), recorded.get("hi")
    if lo is None or hi is None:
        return {"verdict": "unrecorded"}
    verdict = "regressed" if estimate.hi < lo else "improved" if estimate.lo > hi else "ok"
    return {"verdict": verdict, "comparison": "ci-overlap"}


def _adapter_for(
    meta: Any, spec: TaskSpec, options: dict[str, Any], cache: dict[str, PolicyAdapter]
) -> PolicyAdapter:
    from goalbank.registry import get_family

    recorded = dict((meta.config or {}).get("adapter_options") or {})
    # the device a goal was tuned on belongs to that machine: evaluation runs on this one's
    # (CPU unless -O device=... says otherwise); the dtype, which changes the numbers, is kept
    recorded.pop("device", None)
    merged = {**recorded, **options}
    key = f"{meta.adapter}:{sorted(merged.items())}"
    if key not in cache:
        family = get_family(meta.adapter)
        family.check_ready(spec)  # a missing simulator fails before weights load or rollouts
        cache[key] = family.build_adapter(spec, merged)
    return cache[key]


def recorded_spec(meta: Any) -> TaskSpec:
    spec = (meta.config or {}).get("task_spec")
    if not spec:
        raise GoalbankError(
            f"{meta.task}:v{meta.version} does not record its task spec",
            hint="store goals with `goalbank tune`, or evaluate with a task spec from --tasks-dir",
        )
    return spec_from_dict(spec)


def default_ref(bank: Any, task: str, alias: str | None) -> str:
    """The deployed version: `alias` (default prod) if the task has it, else the latest."""
    aliases = bank.aliases(task)
    if alias in (None, "prod"):
        return f"{task}@prod" if "prod" in aliases else task
    if alias == "latest":
        return task
    return f"{task}@{alias}"


@dataclass
class EvalRun:
    """How evaluation episodes run: the episode count (None: as recorded) and the env pool."""

    episodes: int | None = None
    envs: int = 64
    workers: int = 0
    pool: str = "process"
    progress: Progress | None = None

    def run(self, adapter: PolicyAdapter, spec: TaskSpec, goal: torch.Tensor, split: str, n: int,
            label: str) -> SplitResult:
        return evaluate_goal(adapter, spec, goal, split, n, envs=self.envs, workers=self.workers,
                             pool=self.pool, progress=self.progress, label=label)


def checked_adapter(bank_record: Any, spec: TaskSpec, options: dict[str, Any],
                    cache: dict[str, PolicyAdapter], allow_mismatch: bool) -> PolicyAdapter:
    """The adapter the goal was tuned with, rebuilt from its recorded options; refuses a
    different policy unless `allow_mismatch`."""
    from goalbank.deploy import check_goal_matches_policy

    adapter = _adapter_for(bank_record.meta, spec, options, cache)
    problems = check_goal_matches_policy(bank_record.meta, adapter)
    if problems and not allow_mismatch:
        raise IncompatibleGoalError(
            f"{bank_record.ref}: " + "; ".join(problems),
            hint="the base policy changed since this goal was tuned: restore it, re-tune "
            "the goal, or pass --allow-mismatch to evaluate anyway",
        )
    return adapter


def evaluate_split(run: EvalRun, adapter: PolicyAdapter, spec: TaskSpec, record: Any, split: str,
                   prompt_goal: torch.Tensor | None, canonical_goal: torch.Tensor | None = None) -> SplitVerdict:
    """One split: replay the recorded seeds, compare episode by episode, and the prompt (and the
    canonical phrase) beside it on the same seeds."""
    rec = record.meta.metrics.get(split)
    n = int(rec["n"]) if rec and "n" in rec and run.episodes is None else (run.episodes or 500)
    r = run.run(adapter, spec, record.goal.to(adapter.goal_dtype), split, n, record.ref)
    if rec and not same_first_seed(rec.get("seed_set"), r.seed_set):
        rec = {k: v for k, v in rec.items() if k != "episodes"}  # other seeds: no pairing possible
    v = SplitVerdict(split=split, estimate=r.estimate, recorded=rec, **compare(r.values, r.estimate, rec))
    if prompt_goal is not None:
        b = run.run(adapter, spec, prompt_goal, split, n, "prompt")
        v.baseline = b.estimate
        v.baseline_diff = paired_diff_ci(r.values, b.values)
        v.relative_improvement = relative_improvement(b.estimate.mean, r.estimate.mean)
    if canonical_goal is not None:
        c = run.run(adapter, spec, canonical_goal, split, n, "canonical")
        v.canonical, v.canonical_diff = c.estimate, paired_diff_ci(r.values, c.values)
    return v


def evaluate_task(
    bank: Any,
    task: str,
    *,
    alias: str | None = None,
    episodes: int | None = None,
    baseline: bool = False,
    allow_mismatch: bool = False,
    adapter_options: dict[str, Any] | None = None,
    envs: int = 64,
    workers: int = 0,
    pool: str = "process",
    progress: Progress | None = None,
    adapters: dict[str, PolicyAdapter] | None = None,
    trusted_keys: Any = None,
) -> TaskEval:
    """Check, then evaluate one task's deployed goal on every split it records; with
    `trusted_keys`, also report (and require) a valid signature by a trusted key."""
    ref = default_ref(bank, task, alias)
    run = EvalRun(episodes, envs, workers, pool, progress)
    try:
        record = bank.get(ref)  # integrity: checksums of tensors and metadata, shapes, finiteness
        signature = None
        if trusted_keys is not None:
            from goalbank.bank.signing import TrustedKeys, meta_signature_status

            signature = meta_signature_status(bank, record.meta, TrustedKeys.load(trusted_keys)).to_dict()
        spec = recorded_spec(record.meta)
        cache = adapters if adapters is not None else {}
        adapter = checked_adapter(record, spec, adapter_options or {}, cache, allow_mismatch)
        prompt_goal = _prompt_goal(bank, task, adapter, spec) if baseline else None
        canonical = (adapter.initial_goal({**spec.prompt, "text": spec.canonical_prompt}).to(adapter.goal_dtype)
                     if baseline and spec.canonical_prompt and spec.prompt.get("kind") == "text" else None)
        result = TaskEval(task=task, ref=record.ref, status="ok", adapter=adapter.name, signature=signature)
        result.splits = [evaluate_split(run, adapter, spec, record, s, prompt_goal, canonical) for s in spec.eval]
        return result
    except GoalbankError as e:
        return TaskEval(task=task, ref=ref, status="error", error=e.message, hint=e.hint)


def _prompt_goal(bank: Any, task: str, adapter: PolicyAdapter, spec: TaskSpec) -> torch.Tensor:
    """The un-tuned goal: the task's stored prompt version if any, else the prompt encoded now."""
    for info in reversed(bank.infos(task)):
        if info.meta.method == "prompt" and info.meta.policy_fingerprint == adapter.fingerprint:
            return bank.get(info.ref).goal.to(adapter.goal_dtype)
    return adapter.initial_goal(spec.prompt).to(adapter.goal_dtype)


def evaluate_bank(bank: Any, tasks: list[str] | None = None, **kw: Any) -> list[TaskEval]:
    """`goalbank eval --all` (tasks=None) or the named tasks; adapters are shared across tasks."""
    names = bank.tasks() if tasks is None else tasks
    if not names:
        raise GoalbankError(
            f"bank {bank.location} has no tasks to evaluate", hint="tune one first: goalbank tune TASK"
        )
    adapters: dict[str, PolicyAdapter] = {}
    if kw.get("trusted_keys") is not None:
        from goalbank.bank.signing import TrustedKeys

        kw["trusted_keys"] = TrustedKeys.load(kw["trusted_keys"])  # read the key files once
    return [evaluate_task(bank, t, adapters=adapters, **kw) for t in names]


def plot_eval(results: list[TaskEval], path: Path) -> Path | None:
    """Score per task and split with 95% CIs; recorded values as hollow markers."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    rows = [(r, s) for r in results for s in r.splits]
    fig, ax = plt.subplots(figsize=(max(5, 0.9 * len(rows) + 2), 3.8))
    colors = {"ok": "tab:green", "improved": "tab:blue", "regressed": "tab:red", "unrecorded": "tab:gray"}
    for i, (_, s) in enumerate(rows):
        e = s.estimate
        ax.errorbar(
            [i],
            [e.mean],
            yerr=[[e.mean - e.lo], [e.hi - e.mean]],
            fmt="o",
            capsize=4,
            color=colors.get(s.verdict, "black"),
        )
        if s.recorded:
            ax.plot([i + 0.15], [s.recorded["mean"]], marker="D", mfc="none", color="black")
        if s.baseline is not None:
            ax.plot([i - 0.15], [s.baseline.mean], marker="x", color="gray")
    ax.set_xticks(range(len(rows)), [f"{r.task}\n{s.split}" for r, s in rows], fontsize=7)
    ax.set_ylabel("score (95% CI)")
    ax.set_title("goalbank eval: now (dots), recorded (◇), prompt (×)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
