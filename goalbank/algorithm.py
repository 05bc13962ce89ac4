"""Algorithm 1 of the paper for one task, as a short orchestration of goalbank.stages.

Each iteration rolls out with g_ref = the previous goal on fresh training seeds, pairs the
rollouts, optimises the goal alone, keeps a checkpoint and gates it on validation seeds,
evaluates it on the task's held-out seeds (paired across iterations) and stores it in the bank
with its lineage, config, metrics and data provenance. The prompt's own goal is stored first
(method "prompt"), so every later evaluation can compare against it.

A run lives in a folder keyed by its inputs (goalbank.run_folder); re-running the same command
after an interruption resumes: finished episodes and finished iterations are not redone.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from goalbank.config import TuneConfig
from goalbank.errors import IncompatibleGoalError, NoPreferenceSignalError
from goalbank.evaluate import SplitResult
from goalbank.preflight import goal_effect, preflight_warning
from goalbank.protocol import PolicyAdapter
from goalbank.records import goal_sha256
from goalbank.report import TuneReport
from goalbank.run_folder import IterationFolder, RunFolder, runs_root
from goalbank.stages import (
    RankedPairs,
    TuningContext,
    ValidationScores,
    collect_stage,
    evaluate_stage,
    goal_label,
    iteration_seeds,
    open_rollout_set,
    optimise_stage,
    pair_stage,
    select_and_gate,
    split_metrics,
    store_stage,
)
from goalbank.tasks import TaskSpec
from goalbank.trainables import GoalTrainable


def stderr_log() -> Callable[[str], None]:
    from rich.console import Console

    return Console(stderr=True).print


def check_can_tune(ctx: TuningContext, bank: Any) -> None:
    """Everything that would make the run fail late, checked before the first rollout."""
    from goalbank.registry import get_family

    spec, adapter = ctx.spec, ctx.adapter
    if spec.family != adapter.name:
        raise IncompatibleGoalError(f"task {spec.name} is for the {spec.family!r} adapter, not {adapter.name!r}")
    if spec.ranking == "human":
        raise NoPreferenceSignalError(
            f"task {spec.name} is ranked by people, not by a reward",
            hint="use goalbank.labelled.tune_from_labels (what `goalbank tune TASK` runs for such tasks): "
            "it collects rollouts to label, then tunes on the labels given with --labels",
        )
    get_family(spec.family).check_ready(spec)
    problems = bank.compatibility_problems(
        spec.name, adapter=adapter.name, goal_shape=tuple(adapter.goal_shape), dtype=adapter.goal_dtype
    )
    if problems:
        raise IncompatibleGoalError(
            f"cannot tune {spec.name} with {adapter.name}: " + "; ".join(problems),
            hint="a task holds goals of one adapter, shape and dtype: tune under another task name "
            "(a copy of the spec with a new `name`), or use the adapter the task already has",
        )


def start_goal(spec: TaskSpec, adapter: PolicyAdapter, bank: Any, start: str | None) -> tuple[torch.Tensor, int | None]:
    """The goal a run starts from, and its bank version: a stored goal (`--from`), checked
    against this policy, or the prompt's (no version yet)."""
    if start is not None:
        from goalbank.deploy import check_goal_matches_policy

        rec = bank.get(start)
        problems = check_goal_matches_policy(rec.meta, adapter)
        if problems:
            raise IncompatibleGoalError(
                f"cannot start from {rec.ref}: " + "; ".join(problems),
                hint="start from the prompt instead (omit --from)",
            )
        g0, version = rec.goal.to(adapter.goal_dtype), rec.version
    else:
        g0, version = adapter.initial_goal(spec.prompt).detach().to(adapter.goal_dtype), None
    if tuple(g0.shape) != tuple(adapter.goal_shape):
        raise IncompatibleGoalError(f"initial goal has shape {tuple(g0.shape)}, the policy takes {adapter.goal_shape}")
    return g0, version


def store_prompt_goal(bank: Any, ctx: TuningContext, goal: torch.Tensor, baseline: dict[str, SplitResult]) -> int:
    """Store the prompt's goal once; reuse an identical earlier one (same bytes, same policy)."""
    from goalbank.bank.store import tensors_sha256

    sha = tensors_sha256({"goal": goal.detach().cpu().contiguous()})
    if bank.has_task(ctx.spec.name):
        for info in reversed(bank.infos(ctx.spec.name)):
            m = info.meta
            if m.method == "prompt" and m.tensor_sha256 == sha and m.policy_fingerprint == ctx.adapter.fingerprint:
                return m.version
    return store_stage(bank, ctx, goal, method="prompt", metrics=split_metrics(baseline),
                       provenance={"canonical_prompt": ctx.spec.canonical_prompt})


@dataclass
class IterationResult:
    record: dict[str, Any]  # what result.json holds
    goal: torch.Tensor  # the goal after the iteration (g_ref of the next)
    evals: dict[str, SplitResult] | None  # None when the goal did not change
    provenance: dict[str, Any] | None = None  # how an accepted goal was made, stored with it


def run_iteration(ctx: TuningContext, g_ref: torch.Tensor, label: str, it: int, folder: IterationFolder,
                  val: ValidationScores) -> IterationResult:
    """One PGT iteration up to storing: collect -> pair -> optimise -> select and gate -> evaluate."""
    cfg, salt = ctx.cfg, f"train-{ctx.cfg.seed}-{it}"
    out = open_rollout_set(ctx, folder.rollouts_dir, g_ref, label, salt)
    collected = collect_stage(ctx, g_ref, iteration_seeds(ctx, it), label=label, salt=salt, out=out)
    pairs = pair_stage(RankedPairs(cfg.pair_mode, cfg.pairs), collected, seed=cfg.seed * 1000 + it)
    folder.write("pairs.json", {**pairs.to_dict(), "ids": [t.id for t in collected.trajectories]})
    trainable = GoalTrainable(ctx.adapter, g_ref, cfg)
    opt = optimise_stage(ctx, trainable, collected, pairs)
    verdict = select_and_gate(ctx, trainable, opt, val, it)
    n_success = sum(t.success for t in collected.trajectories)
    record: dict[str, Any] = {
        "iteration": it, "version": None, "gate": verdict.gate, "selection": verdict.selection,
        "n_rollouts": len(collected.trajectories), "n_success": n_success, "pairs": len(pairs),
        "optimize": opt.summary(), "history": opt.history,
    }
    if not verdict.accepted:
        ctx.log(f"[yellow]{verdict.message}[/]")
        return IterationResult({**record, verdict.outcome: True, "note": verdict.message}, g_ref, None)
    evals = evaluate_stage(ctx, verdict.candidate, f"iter {it}")
    provenance = {
        "validation": verdict.gate, "selection": verdict.selection, "rollout_set": out.id,
        "rollout_dir": str(out.root), "n_rollouts": len(collected.trajectories), "n_success": n_success,
        "pairs": len(pairs), "pair_mode": pairs.mode, "train_seeds": [collected.seeds[0], collected.seeds[-1]],
        "optimize": opt.summary(), "run_dir": str(folder.path.parent),
    }
    return IterationResult({**record, "metrics": split_metrics(evals)}, verdict.candidate, evals, provenance)


def tune(
    spec: TaskSpec,
    adapter: PolicyAdapter,
    bank: Any,
    cfg: TuneConfig,
    *,
    run_dir: str | os.PathLike[str] | None = None,
    runs_root_dir: str | os.PathLike[str] | None = None,
    start: str | None = None,
    tag: str | None = None,
    progress: Any = None,
    log: Callable[[str], None] | None = None,
) -> TuneReport:
    """Run PGT iterations for `spec` and store every goal in `bank` (see the module docstring)."""
    ctx = TuningContext(spec, adapter, cfg, progress, log or stderr_log())
    check_can_tune(ctx, bank)
    g0, parent = start_goal(spec, adapter, bank, start)
    run = open_run(ctx, bank, g0, start, run_dir, runs_root_dir)
    report = TuneReport(task=spec.name, adapter=adapter.name, run_dir=str(run.path))
    report.baseline = evaluate_stage(ctx, g0, "prompt" if start is None else start)
    if start is None:
        report.preflight = goal_effect(ctx, g0, report.baseline["id"])
        if (warning := preflight_warning(report.preflight)) is not None:
            report.notes.append(warning)
            ctx.log(f"[yellow]warning:[/] {warning}")
    goal, val = g0, ValidationScores(ctx)
    for it in range(1, cfg.iterations + 1):
        folder = run.iteration(it)
        step = resumed_iteration(ctx, folder, it)
        if step is None:
            label = goal_label(spec.name, parent, goal)
            if (step := iteration_or_stop(ctx, goal, label, it, folder, val, report)) is None:
                break
            if start is None and report.prompt_version is None:  # the baseline version, stored once
                report.prompt_version = parent = store_prompt_goal(bank, ctx, g0, report.baseline)
            if step.provenance is not None:
                step.record["version"] = store_stage(bank, ctx, step.goal, method=f"pgt-{cfg.loss}",
                                                     metrics=step.record["metrics"], parent=parent, iteration=it,
                                                     provenance=step.provenance)
                ctx.log(stored_line(spec.name, step.record, step.evals or {}))
            folder.finish({**step.record, "prompt_version": report.prompt_version}, step.goal)
        report.prompt_version = report.prompt_version or step.record.get("prompt_version")
        report.iterations.append(step.record)
        report.evals.append(step.evals or (report.evals[-1] if report.evals else report.baseline))
        report.notes += [step.record["note"]] if step.record.get("note") else []
        goal, parent = step.goal, step.record["version"] if step.record["version"] is not None else parent
    if tag is not None:
        from goalbank.tagging import tag_if_better

        report.tagged = tag_if_better(bank, spec.name, report, tag, ctx.log)
    run.write("report.json", report.to_dict())
    return report


def open_run(ctx: TuningContext, bank: Any, g0: torch.Tensor, start: str | None,
             run_dir: str | os.PathLike[str] | None, root: str | os.PathLike[str] | None) -> RunFolder:
    """This run's folder (named by its inputs unless given), with its config written."""
    spec, adapter, cfg = ctx.spec, ctx.adapter, ctx.cfg
    inputs = {"cfg": cfg.to_dict(), "spec": spec.to_dict(), "fp": adapter.fingerprint, "g0": goal_sha256(g0)}
    run = RunFolder(run_dir) if run_dir else RunFolder.for_inputs(runs_root(bank, root), spec.name, inputs, cfg.seed)
    run.write("config.json", {"tune": cfg.to_dict(), "task": spec.to_dict(), **adapter.identity(), "start": start})
    return run


def resumed_iteration(ctx: TuningContext, folder: IterationFolder, it: int) -> IterationResult | None:
    """A finished iteration read back from its folder (its goal re-evaluated, never re-tuned)."""
    record = folder.result()
    if record is None:
        return None
    goal = folder.goal()
    evals = evaluate_stage(ctx, goal, f"iter {it}") if record.get("version") is not None else None
    return IterationResult(record, goal, evals)


def iteration_or_stop(ctx: TuningContext, goal: torch.Tensor, label: str, it: int, folder: IterationFolder,
                      val: ValidationScores, report: TuneReport) -> IterationResult | None:
    """Run iteration `it`; None when there is nothing left to prefer (after the first iteration)."""
    try:
        return run_iteration(ctx, goal, label, it, folder, val)
    except NoPreferenceSignalError as e:
        if it == 1:
            raise
        msg = f"stopped before iteration {it}: {e.message}"
        report.notes.append(msg)
        ctx.log(f"[yellow]{msg}[/]")
        return None


def stored_line(task: str, record: dict[str, Any], evals: dict[str, SplitResult]) -> str:
    from goalbank.optimize import STOP_REASONS

    o = record["optimize"]
    why = STOP_REASONS.get(o["stop_reason"], o["stop_reason"])
    scores = "  ".join(f"{s} {r.estimate}" for s, r in evals.items())
    return f"iter {record['iteration']}: stored {task}:v{record['version']} {scores}  (kept epoch {o['best_epoch']}; {why})"


__all__ = ["check_can_tune", "run_iteration", "start_goal", "store_prompt_goal", "tune"]
