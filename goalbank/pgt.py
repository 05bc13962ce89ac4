"""Algorithm 1 of the paper for one task: collect -> pair -> optimise -> evaluate -> store.

Each iteration rolls out with g_ref = the previous goal on fresh training seeds, builds pairs,
optimises the goal, evaluates it on the task's held-out seeds (paired across iterations) and
stores it in the bank with its lineage, config, metrics and data provenance. The prompt's own
goal is stored too (method "prompt"), so every later evaluation can compare against it.

A run lives in a directory keyed by its inputs; re-running the same command after an
interruption resumes: finished episodes and finished iterations are not redone.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from goalbank.bank.store import GoalBank
from goalbank.errors import IncompatibleGoalError, NoPreferenceSignalError
from goalbank.evaluate import SplitResult, env_factory, evaluate_goal
from goalbank.pairs import Pairs, select_success, select_top_bottom
from goalbank.progress import bar
from goalbank.protocol import PolicyAdapter
from goalbank.records import RolloutSet, goal_sha256
from goalbank.rollout import collect, make_pool
from goalbank.stats import paired_diff_ci, paired_test
from goalbank.tasks import TaskSpec
from goalbank.tuner import TuneConfig, config_digest, optimize_goal, save_json


@dataclass
class TuneReport:
    task: str
    adapter: str
    run_dir: str
    prompt_version: int | None = None
    baseline: dict[str, SplitResult] = field(default_factory=dict)
    iterations: list[dict[str, Any]] = field(default_factory=list)
    evals: list[dict[str, SplitResult]] = field(default_factory=list)
    preflight: dict[str, Any] = field(default_factory=dict)
    tagged: str | None = None
    notes: list[str] = field(default_factory=list)

    def comparison(self, split: str) -> list[dict[str, Any]]:
        """Each iteration against the prompt on paired seeds: mean, CI, paired difference."""
        base = self.baseline[split]
        rows = [{"stage": "prompt", "estimate": base.estimate, "diff": None, "p": None}]
        for i, ev in enumerate(self.evals, start=1):
            r = ev[split]
            rows.append(
                {
                    "stage": f"iter {i}",
                    "estimate": r.estimate,
                    "diff": paired_diff_ci(r.values, base.values),
                    "p": paired_test(r.values, base.values),
                }
            )
        return rows

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "adapter": self.adapter,
            "run_dir": self.run_dir,
            "prompt_version": self.prompt_version,
            "preflight": self.preflight,
            "tagged": self.tagged,
            "notes": self.notes,
            "iterations": self.iterations,
            "comparison": {
                s: [
                    {
                        "stage": r["stage"],
                        "estimate": r["estimate"].to_dict(),
                        "diff_vs_prompt": r["diff"].to_dict() if r["diff"] else None,
                        "p": r["p"],
                    }
                    for r in self.comparison(s)
                ]
                for s in self.baseline
            },
        }


def select_pairs(cfg: TuneConfig, trajs: list, seed: int) -> Pairs:
    if cfg.selection == "success":
        return select_success([t.success for t in trajs], cfg.pairs, seed=seed)
    return select_top_bottom([t.ret for t in trajs], cfg.pairs, seed=seed)


def _prompt_version(
    bank: GoalBank,
    spec: TaskSpec,
    adapter: PolicyAdapter,
    goal: torch.Tensor,
    metrics: dict[str, Any],
    adapter_options: dict[str, Any] | None = None,
) -> int:
    """Store the prompt's goal once; reuse an identical earlier one (same bytes, same policy)."""
    from goalbank.bank.store import tensors_sha256

    t = goal.detach().cpu().contiguous()
    sha = tensors_sha256({"goal": t})
    if bank.root.exists() and (bank.root / "tasks" / spec.name).exists() and bank.versions(spec.name):
        for info in reversed(bank.infos(spec.name)):
            m = info.meta
            if (
                m.method == "prompt"
                and m.tensor_sha256 == sha
                and m.policy_fingerprint == adapter.fingerprint
            ):
                return m.version
    rec = bank.put(
        spec.name,
        t,
        prompt=spec.prompt,
        adapter=adapter.name,
        policy_fingerprint=adapter.fingerprint,
        metrics=metrics,
        method="prompt",
        config={
            "task_spec": spec.to_dict(),
            "adapter_options": adapter_options or {},
            "adapter_config": adapter.config(),
            "likelihood": adapter.likelihood,
        },
        provenance={"canonical_prompt": spec.canonical_prompt},
    )
    return rec.version


def preflight(
    adapter: PolicyAdapter,
    spec: TaskSpec,
    goal: torch.Tensor,
    base: SplitResult,
    cfg: TuneConfig,
    progress: Any,
) -> dict[str, Any]:
    """Does the goal matter at all? Compare the prompt with contrast goals (zero, negated, a
    wrong prompt) on the same paired seeds; if none differs measurably, PGT has nothing to
    work with (pitfalls note, lesson 1)."""
    n = min(cfg.preflight_episodes, len(base.seeds))
    if n <= 0:
        return {}
    prompt_vals = base.values[:n]
    out: dict[str, Any] = {"episodes": n, "prompt": float(prompt_vals.mean()), "contrasts": {}}
    for name, g in adapter.contrast_goals(goal, spec.prompt).items():
        r = evaluate_goal(
            adapter, spec, g, "id", n, envs=cfg.envs, workers=cfg.workers, progress=progress, label=name
        )
        diff = paired_diff_ci(prompt_vals, r.values)
        out["contrasts"][name] = {
            "score": float(r.values.mean()),
            "diff": diff.to_dict(),
            "p": paired_test(prompt_vals, r.values),
        }
    out["goal_matters"] = any(c["p"] < 0.05 for c in out["contrasts"].values())
    return out


def start_goal(
    spec: TaskSpec, adapter: PolicyAdapter, bank: GoalBank, start: str | None
) -> tuple[torch.Tensor, int | None]:
    """The goal a run starts from, and its bank version: a stored goal (`--from`), checked
    against this policy, or the prompt's (no version yet)."""
    if start is not None:
        rec = bank.get(start)
        from goalbank.deploy import check_goal_matches_policy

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
        raise IncompatibleGoalError(
            f"initial goal has shape {tuple(g0.shape)}, the policy takes {adapter.goal_shape}"
        )
    return g0, version


def tune(
    spec: TaskSpec,
    adapter: PolicyAdapter,
    bank: GoalBank,
    cfg: TuneConfig,
    *,
    run_dir: Path | None = None,
    start: str | None = None,
    tag: str | None = None,
    adapter_options: dict[str, Any] | None = None,
    progress: Any = None,
    log: Callable[[str], None] | None = None,
) -> TuneReport:
    """Run PGT iterations for `spec` and store every goal in `bank` (see module docstring)."""
    if log is None:
        from rich.console import Console

        log = Console(stderr=True).print
    if spec.family != adapter.name:
        raise IncompatibleGoalError(
            f"task {spec.name} is for the {spec.family!r} adapter, not {adapter.name!r}"
        )
    if spec.ranking == "human":
        raise NoPreferenceSignalError(
            f"task {spec.name} is ranked by people, not by a reward",
            hint="use goalbank.labelled.tune_from_labels (what `goalbank tune TASK` runs for such tasks): "
            "it collects rollouts to label, then tunes on the labels given with --labels",
        )
    from goalbank.registry import get_family

    get_family(spec.family).check_ready(spec)
    g0, start_version = start_goal(spec, adapter, bank, start)
    key = config_digest(
        {"cfg": cfg.__dict__, "spec": spec.to_dict(), "fp": adapter.fingerprint, "g0": goal_sha256(g0)}
    )
    if run_dir is None:
        bank.init()
        run_dir = bank.root / "runs" / spec.name / f"{key}-seed{cfg.seed}"
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    save_json(
        run_dir / "config.json",
        {
            "tune": cfg.__dict__,
            "task": spec.to_dict(),
            "adapter": adapter.name,
            "fingerprint": adapter.fingerprint,
            "start": start,
        },
    )
    report = TuneReport(task=spec.name, adapter=adapter.name, run_dir=str(run_dir))
    splits = list(spec.eval)

    def evaluate_all(goal: torch.Tensor, label: str) -> dict[str, SplitResult]:
        return {
            s: evaluate_goal(
                adapter,
                spec,
                goal,
                s,
                cfg.eval_episodes,
                envs=cfg.envs,
                workers=cfg.workers,
                progress=progress,
                label=label,
            )
            for s in splits
        }

    report.baseline = evaluate_all(g0, "prompt" if start is None else start)
    if start is None:
        report.preflight = preflight(adapter, spec, g0, report.baseline["id"], cfg, progress)
        if report.preflight and not report.preflight["goal_matters"]:
            others = ", ".join(f"{k} {c['score']:.3f}" for k, c in report.preflight["contrasts"].items())
            msg = (
                f"pre-flight: the prompt's goal has no measurable effect (prompt {report.preflight['prompt']:.3f} "
                f"vs {others} on {report.preflight['episodes']} paired episodes). PGT needs a goal that steers "
                "the policy; expect no gain, and read any change below as noise unless its CI clears zero."
            )
            report.notes.append(msg)
            log(f"[yellow]warning:[/] {msg}")

    goal, parent = g0, start_version
    val_cache: dict[str, Any] = {}
    for it in range(1, cfg.iterations + 1):
        it_dir = run_dir / f"iter-{it}"
        done_file = it_dir / "result.json"
        if done_file.exists():  # resume: this iteration finished before
            res = json.loads(done_file.read_text())
            goal = load_file(str(it_dir / "goal.safetensors"))["goal"]
            parent = res["version"] if res["version"] is not None else parent
            report.prompt_version = report.prompt_version or res.get("prompt_version")
            report.iterations.append(res)
            report.evals.append(evaluate_all(goal, f"iter {it}"))
            continue
        # 1. roll out with g_ref = previous goal, on fresh training seeds
        g_ref = goal
        ref_label = f"{spec.name}:v{parent}" if parent is not None else f"prompt ({goal_sha256(g_ref)[:12]})"
        seeds = spec.rollout_seeds.seeds(cfg.rollouts, offset=(it - 1) * cfg.rollouts)
        rollouts = RolloutSet(it_dir / "rollouts")
        rollouts.open(
            {
                "task": spec.name,
                "split": "train",
                "adapter": adapter.name,
                "policy_fingerprint": adapter.fingerprint,
                "adapter_config": adapter.config(),  # e.g. STEVE-1's guidance scale
                "goal_ref": ref_label,
                "max_steps": spec.max_steps,
                "sample_salt": f"train-{cfg.seed}-{it}",
            },
            g_ref,
        )
        pool = make_pool(env_factory(spec, "train", adapter), min(cfg.envs, len(seeds)), cfg.workers)
        try:
            with bar(progress, f"iter {it}: rollouts", len(seeds)) as advance:
                trajs, _ = collect(
                    adapter,
                    pool,
                    g_ref,
                    seeds,
                    max_steps=spec.max_steps,
                    scenario="train",
                    goal_ref=ref_label,
                    salt=f"train-{cfg.seed}-{it}",
                    out=rollouts,
                    progress=advance,
                )
        finally:
            pool.close()
        # 2-3. rank and pair
        try:
            pairs = select_pairs(cfg, trajs, seed=cfg.seed * 1000 + it)
        except NoPreferenceSignalError as e:
            if it == 1:
                raise
            msg = f"stopped before iteration {it}: {e.message}"
            report.notes.append(msg)
            log(f"[yellow]{msg}[/]")
            break
        save_json(it_dir / "pairs.json", {**pairs.to_dict(), "ids": [t.id for t in trajs]})
        # 4. optimise the goal alone
        opt = optimize_goal(adapter, trajs, pairs, g_ref, cfg, progress=progress)
        candidate, selection = opt.goal, None
        if cfg.select == "validation":
            selection = _select_on_validation(adapter, spec, cfg, opt.checkpoints, val_cache, progress)
            if selection is not None:
                candidate = opt.checkpoints[selection["epoch"]]
        # gate on validation seeds (never the reported ones): a candidate significantly worse
        # than g_ref is rejected, and the next iteration starts again from g_ref
        gate = (
            None
            if torch.equal(candidate, g_ref)
            else _validation_gate(adapter, spec, cfg, g_ref, candidate, val_cache, progress)
        )
        skip = None
        if torch.equal(candidate, g_ref):
            skip = (
                "unchanged",
                f"iteration {it}: no optimised goal beat g_ref "
                + ("on validation seeds" if selection else "on held-out pairs")
                + "; the goal is unchanged",
            )
        elif gate and gate["rejected"]:
            skip = (
                "rejected",
                f"iteration {it} rejected: on {gate['episodes']} validation seeds the new goal scored "
                f"{gate['candidate']:.3f} vs {gate['reference']:.3f} (diff {gate['diff']['mean']:+.3f} "
                f"[{gate['diff']['lo']:+.3f}, {gate['diff']['hi']:+.3f}]); keeping the previous goal",
            )
        if skip is not None:
            report.notes.append(skip[1])
            log(f"[yellow]{skip[1]}[/]")
            res = {
                "iteration": it,
                "version": None,
                skip[0]: True,
                "gate": gate,
                "selection": selection,
                "n_rollouts": len(trajs),
                "n_success": sum(t.success for t in trajs),
                "pairs": len(pairs),
                "optimize": opt.summary(),
                "history": opt.history,
                "prompt_version": report.prompt_version,
            }
            save_file({"goal": g_ref.detach().cpu().contiguous()}, str(it_dir / "goal.safetensors"))
            save_json(done_file, res)
            report.iterations.append(res)
            report.evals.append(report.evals[-1] if report.evals else report.baseline)
            continue
        goal = candidate
        # evaluate on the held-out scenario sets (paired seeds)
        ev = evaluate_all(goal, f"iter {it}")
        report.evals.append(ev)
        if report.prompt_version is None and start is None:
            report.prompt_version = _prompt_version(
                bank,
                spec,
                adapter,
                g0,
                {s: r.metric_record() for s, r in report.baseline.items()},
                adapter_options,
            )
            parent = report.prompt_version
        n_success = sum(t.success for t in trajs)
        rec = bank.put(
            spec.name,
            goal,
            prompt=spec.prompt,
            adapter=adapter.name,
            policy_fingerprint=adapter.fingerprint,
            metrics={s: r.metric_record() for s, r in ev.items()},
            parent=parent,
            method=f"pgt-{cfg.loss}",
            config={
                "tune": cfg.__dict__,
                "loss": cfg.loss_config().to_dict(),
                "likelihood": adapter.likelihood,
                "adapter_config": adapter.config(),
                "iteration": it,
                "task_spec": spec.to_dict(),
                "adapter_options": adapter_options or {},
            },
            provenance={
                "validation": gate,
                "selection": selection,
                "rollout_set": rollouts.id,
                "rollout_dir": str(rollouts.root),
                "n_rollouts": len(trajs),
                "n_success": n_success,
                "pairs": len(pairs),
                "pair_mode": pairs.mode,
                "train_seeds": [seeds[0], seeds[-1]],
                "optimize": opt.summary(),
                "run_dir": str(run_dir),
            },
        )
        parent = rec.version
        res = {
            "iteration": it,
            "version": rec.version,
            "prompt_version": report.prompt_version,
            "gate": gate,
            "selection": selection,
            "n_rollouts": len(trajs),
            "n_success": n_success,
            "pairs": len(pairs),
            "optimize": opt.summary(),
            "history": opt.history,
            "metrics": {s: r.metric_record() for s, r in ev.items()},
        }
        save_file({"goal": goal.detach().cpu().contiguous()}, str(it_dir / "goal.safetensors"))
        save_json(done_file, res)
        report.iterations.append(res)
        log(
            f"iter {it}: stored {spec.name}:v{rec.version} "
            + "  ".join(f"{s} {r.estimate}" for s, r in ev.items())
            + f"  (best epoch {opt.best_epoch}, {opt.stop_reason})"
        )
    if tag is not None:
        report.tagged = _tag_if_better(bank, spec, report, tag, log)
    save_json(run_dir / "report.json", report.to_dict())
    return report


def _val_values(
    adapter: PolicyAdapter,
    spec: TaskSpec,
    cfg: TuneConfig,
    g: torch.Tensor,
    cache: dict[str, Any],
    progress: Any,
    label: str,
) -> Any:
    """Validation-seed results of a goal, computed once per distinct goal."""
    key = goal_sha256(g)
    if key not in cache:
        n = min(cfg.val_episodes, spec.validation.seeds.count)
        cache[key] = evaluate_goal(
            adapter, spec, g, "val", n, envs=cfg.envs, workers=cfg.workers, progress=progress, label=label
        ).values
    return cache[key]


def _select_on_validation(
    adapter: PolicyAdapter,
    spec: TaskSpec,
    cfg: TuneConfig,
    checkpoints: dict[int, torch.Tensor],
    cache: dict[str, Any],
    progress: Any,
) -> dict[str, Any] | None:
    """Pick the checkpoint (g_ref = epoch 0 included) with the best validation score."""
    if cfg.val_episodes <= 0 or not checkpoints:
        return None
    scores = {
        e: float(_val_values(adapter, spec, cfg, g, cache, progress, f"epoch {e}").mean())
        for e, g in sorted(checkpoints.items())
    }
    best = max(scores, key=lambda e: (scores[e], -e))  # ties: the earliest (closest to g_ref)
    return {"epoch": best, "scores": {str(e): v for e, v in scores.items()}}


def _validation_gate(
    adapter: PolicyAdapter,
    spec: TaskSpec,
    cfg: TuneConfig,
    g_ref: torch.Tensor,
    candidate: torch.Tensor,
    cache: dict[str, Any],
    progress: Any,
) -> dict[str, Any] | None:
    """Paired comparison of candidate and g_ref on validation seeds; rejects a significant drop."""
    n = min(cfg.val_episodes, spec.validation.seeds.count)
    if n <= 0:
        return None

    ref = _val_values(adapter, spec, cfg, g_ref, cache, progress, "g_ref")
    new = _val_values(adapter, spec, cfg, candidate, cache, progress, "candidate")
    diff = paired_diff_ci(new, ref)
    return {
        "episodes": n,
        "reference": float(ref.mean()),
        "candidate": float(new.mean()),
        "diff": diff.to_dict(),
        "p": paired_test(new, ref),
        "rejected": bool(diff.hi < 0),
    }


def _tag_if_better(
    bank: GoalBank, spec: TaskSpec, report: TuneReport, alias: str, log: Callable[[str], None]
) -> str | None:
    """Move `alias` to the best iteration only if it beats the prompt on paired id seeds."""
    rows = report.comparison("id")[1:]
    stored = [i for i in range(len(rows)) if report.iterations[i].get("version") is not None]
    if not stored:
        msg = f"not tagging @{alias}: no iteration produced an accepted goal"
        report.notes.append(msg)
        log(f"[yellow]{msg}[/]")
        return None
    best = max(stored, key=lambda i: rows[i]["estimate"].mean)
    diff, p = rows[best]["diff"], rows[best]["p"]
    version = report.iterations[best]["version"]
    if diff.lo > 0 and p < 0.05:
        if bank.aliases(spec.name).get(alias) == version:
            log(f"{spec.name}@{alias} already points to v{version}")
            return f"{spec.name}:v{version}"
        bank.tag(
            f"{spec.name}:v{version}",
            alias,
            reason=f"pgt iter {best + 1}: +{diff.mean:.3f} [{diff.lo:.3f}, {diff.hi:.3f}] vs prompt (p={p:.2g})",
        )
        log(f"tagged {spec.name}:v{version} as @{alias}")
        return f"{spec.name}:v{version}"
    msg = (
        f"not tagging @{alias}: the best iteration ({best + 1}) is not significantly better than the prompt "
        f"(diff {diff.mean:+.3f} [{diff.lo:.3f}, {diff.hi:.3f}], p={p:.2g})"
    )
    report.notes.append(msg)
    log(f"[yellow]{msg}[/]")
    return None


def plot_iterations(report: TuneReport, path: Path) -> Path | None:
    """The paper's iteration figure for one task: score per iteration, id and ood, with CIs."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for split, color in zip(report.baseline, ("black", "saddlebrown", "tab:blue", "tab:green"), strict=False):
        rows = report.comparison(split)
        xs = list(range(len(rows)))
        m = [r["estimate"].mean for r in rows]
        lo = [r["estimate"].mean - r["estimate"].lo for r in rows]
        hi = [r["estimate"].hi - r["estimate"].mean for r in rows]
        ax.errorbar(xs, m, yerr=[lo, hi], marker="o", capsize=3, color=color, label=split)
    ax.set_xticks(
        range(len(report.evals) + 1), ["prompt", *[f"it {i}" for i in range(1, len(report.evals) + 1)]]
    )
    ax.set_title(f"PGT on {report.task}")
    ax.set_ylabel("score (95% CI)")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


__all__ = ["TuneReport", "plot_iterations", "preflight", "select_pairs", "tune"]
