"""Task sequences for experiment 6: PGT (one goal per task, frozen policy) and the full
fine-tuning baselines (NCL, EWC, ER, KD), each stage with the shared protocol, every task
re-evaluated on the eval seeds after every stage (the matrix R[stage][task])."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalbank.algorithm import tune
from goalbank.bank.store import GoalBank
from goalbank.baselines.continual_regularizers import TaskMemory, factory, remember
from goalbank.baselines.full_finetune import finetune_stage
from goalbank.errors import NoPreferenceSignalError
from goalbank.fileio import stable_digest
from goalbank.protocol import PolicyAdapter
from goalbank.reproduce.cells import CellStore
from goalbank.reproduce.runs import Runner, iteration_record
from goalbank.tasks import TaskSpec


def _row(runner: Runner, adapter: PolicyAdapter, specs: list[TaskSpec], goals: dict[str, torch.Tensor],
         label: str) -> dict[str, list[list[float]]]:
    """One matrix row per split: every task with its current goal."""
    per_task = [runner.evaluate(adapter, s, goals[s.name], f"{s.name} {label}") for s in specs]
    return {split: [t[split] for t in per_task] for split in per_task[0]}


def _finish(runner: Runner, adapter: PolicyAdapter, specs: list[TaskSpec], goals: dict[str, torch.Tensor],
            rows: list[dict[str, list[list[float]]]], t0: float, **extra: Any) -> dict[str, Any]:
    splits = list(rows[0])
    return {"tasks": [s.name for s in specs], "matrix": {sp: [r[sp] for r in rows] for sp in splits},
            "sweep_score": float(np.mean([runner.sweep_score(adapter, s, goals[s.name]) for s in specs])),
            "seconds": round(time.perf_counter() - t0, 1), **extra}  # fmt: skip


def pgt_sequence(runner: Runner, seed: int, lr: float | None) -> dict[str, Any]:
    specs = [runner.spec(t) for t in runner.cfg.continual_tasks]
    adapter = runner.adapter(specs[0])
    goals = {s.name: adapter.initial_goal(s.prompt) for s in specs}
    rows, notes, stages, t0 = [], [], [], time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        bank = GoalBank(Path(tmp) / "bank")
        for spec in specs:
            over = {"iterations": runner.cfg.continual_iterations, **({"lr": lr} if lr is not None else {})}
            try:
                report = tune(spec, adapter, bank, runner.tune_config(spec, seed, **over), progress=runner.progress,
                              log=lambda _m: None)  # fmt: skip
            except NoPreferenceSignalError as e:  # as the weight methods do: this task keeps its prompt
                notes.append(f"{spec.name}: {e.message}")
            else:
                goals[spec.name] = bank.get(f"{spec.name}:v{max(bank.versions(spec.name))}").goal  # read back
                stages += [iteration_record(it) for it in report.iterations]
                notes += [f"{spec.name} iteration {it.get('iteration')}: {it.get('outcome')}" for it in report.iterations]
            rows.append(_row(runner, adapter, specs, goals, "(PGT)"))
    return _finish(runner, adapter, specs, goals, rows, t0, method="pgt", lr=lr, notes=notes, iterations=stages)


def weights_sequence(runner: Runner, seed: int, method: str, lr: float, strength: float) -> dict[str, Any]:
    specs = [runner.spec(t) for t in runner.cfg.continual_tasks]
    adapter = runner.adapter(specs[0])  # one policy, trained task after task
    goals = {s.name: adapter.initial_goal(s.prompt).detach() for s in specs}
    memory: list[TaskMemory] = []
    rows, notes, stages, t0 = [], [], [], time.perf_counter()
    for spec in specs:
        cfg = runner.tune_config(spec, seed, iterations=runner.cfg.continual_iterations)
        used, data = 0, None
        for it in range(1, cfg.iterations + 1):
            try:
                info = finetune_stage(adapter, spec, goals[spec.name], cfg, lr, it, runner.progress, seed_offset=used,
                                      trainable_factory=factory(method, strength, memory, cfg))  # fmt: skip
            except NoPreferenceSignalError as e:
                notes.append(f"{spec.name} iteration {it}: {e.message}")
                break
            used, data = used + info["n_rollouts"], info["data"]
            notes.append(f"{spec.name} iteration {it}: {info['outcome']}")
            stages.append(iteration_record(info))
        if data is not None and (mem := remember(adapter, goals[spec.name], *data, method, cfg)) is not None:
            memory.append(mem)
        rows.append(_row(runner, adapter, specs, goals, f"({method})"))
    return _finish(runner, adapter, specs, goals, rows, t0, method=method, lr=lr, strength=strength, notes=notes,
                   iterations=stages)


def sequence_digest(runner: Runner, seed: int) -> str:
    """What a sequence depends on beyond its method and hyperparameters: every task's spec and
    policy, and the resolved tuning config of each stage (so a changed default reads no old cell)."""
    c = runner.cfg
    stages = [runner.tune_config(runner.spec(t), seed, iterations=c.continual_iterations).to_dict() for t in c.continual_tasks]
    return stable_digest([runner.tasks_digest(c.continual_tasks), c.continual_iterations, stages])


def pgt_cell(runner: Runner, cells: CellStore, seed: int, lr: float | None) -> dict[str, Any]:
    key = ("cl", "pgt", seed, lr, sequence_digest(runner, seed))
    return cells.get(key, lambda: pgt_sequence(runner, seed, lr))


def weights_cell(runner: Runner, cells: CellStore, seed: int, method: str, lr: float, strength: float) -> dict[str, Any]:
    key = ("cl", method, seed, lr, strength, sequence_digest(runner, seed))
    return cells.get(key, lambda: weights_sequence(runner, seed, method, lr, strength))


__all__ = ["pgt_cell", "pgt_sequence", "sequence_digest", "weights_cell", "weights_sequence"]
