"""Run the selected experiments and write the report folder, after each experiment finishes.

    report.md      every table, with paired 95% CIs and episode counts, and each claim's verdict
    results.json   every number (per-episode results stay in cells/)
    config.json    the exact budget, the goalbank version, the command that made it and every later one
    <name>.png     one figure per experiment
    cells/         the finished runs: a rerun reads them back and redoes nothing
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import platform
import sys
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

import torch

from goalbank.fileio import atomic_write_bytes, read_json, write_json
from goalbank.reproduce.cells import CellBusy, CellStore, claimed
from goalbank.reproduce.config import ReproduceConfig
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.registry import EXPERIMENTS
from goalbank.reproduce.runs import CELL_SCHEMA, Runner


def header(cfg: ReproduceConfig, wall: dict[str, float], finished: list[str], compute: tuple[int, float] | None = None,
           pending: list[str] | None = None, by_experiment: dict[str, float] | None = None) -> list[str]:
    """The protocol, the time spent, and which experiments have no result yet."""
    c = cfg
    return [
        "# goalbank reproduce: the paper's experiments on the embedded default (BabyAI)", "",
        f"{'A --quick smoke run: the numbers mean nothing. ' if c.quick else ''}Every method gets the same "
        f"protocol: {c.iterations} iteration(s) (the loss ablation and sample efficiency: 1; continual: {c.continual_iterations} per task) of {c.rollouts} rollouts (more blocks until {c.min_winners} winners, "
        f"at most {c.max_iteration_rollouts}), {c.epochs} epochs, checkpoint selection on {c.val_episodes} "
        f"validation seeds, hyperparameters chosen on {c.sweep_episodes} further validation seeds, and "
        f"{c.eval_episodes} paired evaluation seeds per split for every reported number (± is the 95% CI "
        f"half-width; differences are paired, with 95% CIs). Tuning seeds: {', '.join(map(str, c.seeds))}.", "",
        "Wall time of each experiment's last attempt that computed a run (runs read back from `cells/` cost "
        "nothing, and a resumed experiment's earlier sessions are not in it: the compute line counts them): "
        + ", ".join(f"{k} {f'{wall[k]:.0f} s' if k in wall else 'not recorded'}" for k in finished) + ".", "",
        *([f"Compute in the finished runs (each run's own `seconds`, summed over {compute[0]} runs in `cells/`, "
           f"across every session that resumed this folder): {compute[1] / 3600:.1f} run-hours (each run's wall time)"
           + (" (per experiment, a run shared with another counted in each: "
              + ", ".join(f"{k} {v / 3600:.1f}" for k, v in by_experiment.items()) + ")" if by_experiment else "")
           + ".", ""] if compute else []),
        *([f"**Not run yet:** {', '.join(f'`{n}`' for n in pending)}. Their claims have no verdict here.", ""]
          if pending else []),
    ]  # fmt: skip


def write_report(out: Path, cfg: ReproduceConfig, results: dict[str, Any], experiments: dict[str, Experiment],
                 wall: dict[str, float], compute: tuple[int, float] | None = None) -> None:
    by_experiment = {k: r["compute_s"] for k, r in results.items() if "compute_s" in r}
    lines = header(cfg, wall, list(results), compute, [n for n in experiments if n not in results], by_experiment)
    verdicts = [v for r in results.values() for v in r.get("verdicts", [])]
    if verdicts:
        lines += ["## The claims: the paper's, and goalbank's own where marked", "",
                  "Each verdict counts the cells (task, seed, split) significantly better, within noise and significantly "
                  "worse (paired 95% CIs), and gives the mean of their differences with a 95% CI that treats the "
                  "cells as independent (the tuning seeds share their training and evaluation seeds, so it is too "
                  "narrow).", ""]
        lines += [verdict_line(v) for v in verdicts] + [""]
    for name, result in results.items():
        exp = experiments[name]
        lines += [f"## {exp.title} (`{name}`)", "", f"Claim: {exp.claim}.", "", *exp.render(result), ""]
        if (out / f"{name}.png").exists():
            lines += [f"![{name}]({name}.png)", ""]
    atomic_write_bytes(out / "report.md", "\n".join(lines).encode())


def verdict_line(v: dict[str, Any]) -> str:
    p = v.get("pooled")
    pooled = f"; mean difference {p['mean']:+.3f} [{p['lo']:+.3f}, {p['hi']:+.3f}] over {p['cells']} cells" if p else ""
    return f"- **{v['label']}**: {v['claim']} ({v['wins']} better, {v['ties']} within noise, {v['losses']} worse{pooled})"


def merged(out: Path, protocol: str, results: dict[str, Any], wall: dict[str, float], name: str,
           result: dict[str, Any], took: float | None) -> tuple[dict[str, Any], dict[str, float]]:
    """`name`'s fresh result over what `results.json` holds now (another worker may have written
    it since), over what this worker read at its start. `took` is None when this attempt computed
    no run: the wall time of the last attempt that did is kept, not replaced by a read-back's."""
    disk = read_json(out / "results.json") if (out / "results.json").exists() else {}
    theirs = disk if disk.get("protocol") == protocol else {}
    kept = {**wall, **theirs.get("wall_s", {})}
    return {**results, **theirs.get("experiments", {}), name: result}, {**kept, **({name: took} if took is not None else {})}


def record_config(path: Path, cfg: ReproduceConfig, command: str) -> None:
    """Write the budget, versions and command; a later command on the same budget (a resume, an
    `--only` re-render) joins `commands` rather than replacing the command that made the folder.
    `torch_threads` lists every intra-op thread count that wrote here: the count moves the starting
    goals in float rounding, so an exact rerun needs the same one. The versions are the latest
    writer's."""
    earlier = read_json(path) if path.exists() else {}
    budget = json.loads(json.dumps(cfg.to_dict(), default=str))  # as read back: tuples are lists
    same = earlier.get("config") == budget
    commands = [c for c in (earlier.get("commands", [earlier.get("command")]) if same else []) if c]
    if command not in commands:
        commands.append(command)
    threads = sorted({*(earlier.get("torch_threads", []) if same else []), torch.get_num_threads()})
    write_json(path, {"config": budget, "goalbank": version("goalbank"), "command": commands[0], "commands": commands,
                      "python": sys.version.split()[0], "torch": torch.__version__, "torch_threads": threads,
                      "machine": platform.platform()})  # fmt: skip


def helped(held: list[Experiment], runner: Runner, cells: CellStore, log: Callable[[str], None],
           announced: set[str]) -> bool:
    """Compute cells of experiments other workers hold, walking each from the other end, so the
    last experiment left is not one core's work; True if any cell was computed.

    The result is dropped: the holder reads these cells back and reports the experiment in its
    own order. A cell the holder (or anyone) is computing ends the walk."""
    before = len(cells.computed)
    for exp in held:
        if exp.name not in announced:
            log(f"{exp.name}: helping the worker that holds it, from the other end")
            announced.add(exp.name)
        with contextlib.suppress(CellBusy):  # a cell in progress: the walk resumes at the next poll
            exp.run(dataclasses.replace(runner, reverse=True), cells)
    return len(cells.computed) > before


def reproduce(out: Path, cfg: ReproduceConfig, experiments: list[Experiment], command: str,
              progress: Any = None, log: Callable[[str], None] = print, poll_s: float = 30.0) -> dict[str, Any]:
    """Run `experiments` into `out`; finished cells are reused, so an interrupted run resumes.

    Workers sharing `out` split the work: each experiment is claimed while a worker runs it, and
    each cell while one computes it. An experiment (or one of its cells) another worker holds is
    retried after the others; once only such experiments are left, a worker helps with their
    cells from the other end (`helped`), and polls every `poll_s` seconds when none is left to help."""
    out.mkdir(parents=True, exist_ok=True)
    cells = CellStore(out / "cells", {"protocol": cfg.protocol(), "schema": CELL_SCHEMA})
    runner = Runner(cfg, progress, log)
    earlier = read_json(out / "results.json") if (out / "results.json").exists() else {}
    # results of another budget (a --quick run into a full run's folder) are never mixed in
    results: dict[str, Any] = earlier.get("experiments", {}) if earlier.get("protocol") == cells.protocol else {}
    wall: dict[str, float] = {}  # per experiment: its last attempt that computed a run
    spent: dict[str, float] = {}  # this worker's time per experiment, attempts cut short by a busy cell included
    made: dict[str, int] = {}  # runs this worker computed per experiment, over the same attempts
    with claimed(out / "workers" / "report.lock", wait=True):
        record_config(out / "config.json", cfg, command)
    pending, deferred, announced = list(experiments), set(), set()
    while pending:
        busy, held = [], []  # held: experiments another worker holds, not merely a cell of them
        for exp in pending:
            if exp.name not in deferred:
                log(f"[bold]{exp.name}[/]: {exp.title}")
            t0, before = time.perf_counter(), len(cells.computed)
            try:
                with claimed(out / "workers" / f"{exp.name}.lock"):
                    cells.track()
                    result = exp.run(runner, cells)
                    result = {**result, "compute_s": cells.compute(cells.used)[1]}
            except CellBusy as e:  # another worker holds it or one of its cells: do other work, come back
                if e.name == exp.name:  # the experiment itself, not a cell it shares with another
                    held.append(exp)
                if exp.name not in deferred:
                    log(f"{exp.name}: {e}; coming back to it after the others")
                deferred.add(exp.name)
                busy.append(exp)
                continue
            finally:
                spent[exp.name] = spent.get(exp.name, 0.0) + time.perf_counter() - t0
                made[exp.name] = made.get(exp.name, 0) + len(cells.computed) - before
            with claimed(out / "workers" / "report.lock", wait=True):  # other workers' experiments are kept
                took = spent[exp.name] if made[exp.name] else None
                results, wall = merged(out, cells.protocol, results, wall, exp.name, result, took)
                if exp.plot is not None:
                    exp.plot(result, out / f"{exp.name}.png")
                write_json(out / "results.json", {"protocol": cells.protocol, "experiments": results, "wall_s": wall})
                ordered = {k: results[k] for k in EXPERIMENTS if k in results}  # the paper's order, --only runs kept
                write_report(out, cfg, ordered, EXPERIMENTS, wall, cells.compute())
        if busy and len(busy) == len(pending) and not helped(held, runner, cells, log, announced):
            time.sleep(poll_s)  # every experiment left waits on another worker, and nothing was left to help with
        pending = busy
    return {"results": results, "wall_s": wall, "computed": cells.computed}


__all__ = ["reproduce", "write_report"]
