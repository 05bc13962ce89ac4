"""`goalbank reproduce`: the --quick pipeline end to end (CI's check), resuming, bad input, and
the pieces its baselines rest on (PEFT injection, verdicts)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from goalbank.reproduce.tables import diff_text, verdict


def reproduce_cli(*args: str, timeout: int = 2400) -> subprocess.CompletedProcess:
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1")
    return subprocess.run([sys.executable, "-m", "goalbank.cli.app", "reproduce", *args], capture_output=True,
                          text=True, env=env, timeout=timeout)  # fmt: skip


@pytest.mark.slow(reason="every experiment of the paper end to end at the smallest budget that gives each a "
                  "table (--quick), on two workers, then a rerun: about 85 s alone, 117-136 s beside other tests")
@pytest.mark.timeout(1200)  # at the old quick size, 341 s with a CPU-bound process beside the suite
@pytest.mark.processes
def test_reproduce_quick_on_two_workers_writes_the_whole_report_and_a_rerun_redoes_nothing(tmp_path: Path) -> None:
    from goalbank.reproduce.registry import EXPERIMENTS

    out = tmp_path / "report"
    first = reproduce_cli("--quick", "--out", str(out), "--workers", "2")  # this process and one more
    assert first.returncode == 0, first.stderr[-3000:]
    worker_log = (out / "workers" / "worker-2.log").read_text()
    counts = [int(re.search(r"\((\d+) runs computed", text).group(1)) for text in (first.stdout, worker_log)]  # type: ignore[union-attr]
    assert counts[0] > 0 and counts[1] > 0, counts  # both did part of the work...
    assert sum(counts) == len(list((out / "cells").rglob("*.json")))  # ...and no run was computed twice
    report = (out / "report.md").read_text()
    results = json.loads((out / "results.json").read_text())["experiments"]
    config = json.loads((out / "config.json").read_text())
    assert set(results) == set(EXPERIMENTS)  # every experiment...
    places = [report.index(f"(`{name}`)") for name in EXPERIMENTS]
    assert places == sorted(places)  # ...in the paper's order in the report
    for name, exp in EXPERIMENTS.items():
        assert f"(`{name}`)" in report and (out / f"{name}.png").stat().st_size > 1000
        assert exp.render(results[name]), name  # a table with rows
    assert config["config"]["quick"] is True and config["goalbank"] and "reproduce --quick" in config["command"]
    labels = {v["label"] for r in results.values() for v in r["verdicts"]}
    assert labels <= {"reproduced", "not reproduced", "mixed"} and labels
    assert "95% CI" in report and "## The claims: the paper's" in report and "mean difference" in report
    again = reproduce_cli("--quick", "--out", str(out))
    assert again.returncode == 0, again.stderr[-3000:]
    assert "(0 runs computed" in again.stdout
    assert json.loads((out / "results.json").read_text())["experiments"] == results


def test_an_unknown_experiment_is_a_clear_error_and_writes_nothing(tmp_path: Path) -> None:
    r = reproduce_cli("--only", "gain_tabel", "--out", str(tmp_path / "r"), timeout=120)
    assert r.returncode != 0 and "unknown experiment 'gain_tabel'" in r.stderr and "gain_table" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "r").exists()


def test_the_cli_lists_the_registry_s_experiments() -> None:
    from goalbank.cli.reproduce_commands import EXPERIMENT_NAMES

    from goalbank.reproduce.registry import EXPERIMENTS

    assert tuple(EXPERIMENTS) == EXPERIMENT_NAMES


def test_a_run_takes_every_experiment_once_cheapest_first_and_only_keeps_that_order() -> None:
    from goalbank.reproduce.registry import EXPERIMENTS, RUN_ORDER, select

    assert sorted(RUN_ORDER) == sorted(EXPERIMENTS)
    assert [e.name for e in select(None)] == list(RUN_ORDER)
    assert RUN_ORDER.index("gain_table") < RUN_ORDER.index("multitask")  # the six-task fine-tunes go last
    assert [e.name for e in select(["multitask", "gain_table"])] == ["gain_table", "multitask"]


def test_cells_are_reused_by_key_and_never_across_protocols(tmp_path: Path) -> None:
    from goalbank.reproduce.cells import CellStore

    calls = []
    a = CellStore(tmp_path, {"eval_episodes": 10})
    assert a.get(("x", 1), lambda: calls.append(1) or {"v": [1.0]}) == {"v": [1.0]}
    assert a.get(("x", 1), lambda: calls.append(2) or {"v": [2.0]}) == {"v": [1.0]} and calls == [1]
    b = CellStore(tmp_path, {"eval_episodes": 20})  # another budget never reads the first one's cells
    assert b.get(("x", 1), lambda: calls.append(3) or {"v": [3.0]}) == {"v": [3.0]} and calls == [1, 3]


@pytest.mark.parametrize(
    ("diffs", "kind", "label"),
    [
        ([(0.1, 0.05, 0.15)] * 3, "beats", "reproduced"),
        ([(0.1, 0.05, 0.15), (0.0, -0.05, 0.05)], "beats", "reproduced"),
        ([(0.1, 0.05, 0.15), (-0.1, -0.15, -0.05)], "beats", "mixed"),
        ([(0.0, -0.05, 0.05)] * 2, "beats", "not reproduced"),
        ([(0.0, -0.05, 0.05), (0.0, -0.05, 0.05), (-0.1, -0.15, -0.05)], "matches", "mixed"),
        ([(-0.1, -0.15, -0.05)] * 2, "matches", "not reproduced"),
    ],
)
def test_verdicts_follow_the_cis(diffs, kind, label) -> None:
    v = verdict("claim", [{"mean": m, "lo": lo, "hi": hi} for m, lo, hi in diffs], kind=kind)
    assert v.label == label


@pytest.mark.parametrize("method", ["lora", "bitfit", "vera"])
def test_peft_baselines_start_as_the_frozen_policy_and_train_only_their_parameters(method: str) -> None:
    from goalbank.baselines.peft_weights import inject
    from goalbank.registry import get_family
    from goalbank.tasks import load_task

    spec = load_task("pickup_blue_box")
    adapter = get_family("babyai").build_adapter(spec)
    policy = adapter.modules()[0]
    obs = {k: torch.as_tensor(v) for k, v in _observations(spec, adapter).items()}
    goal = adapter.initial_goal(spec.prompt)
    before = _logits(adapter, obs, goal)
    base = {n: p.detach().clone() for n, p in policy.named_parameters()}
    params = inject(adapter, method, seed=3)
    assert not any(m.training for m in policy.modules())  # evaluated as the frozen policy was
    assert torch.allclose(_logits(adapter, obs, goal), before, atol=1e-6)  # identity at the start
    torch.manual_seed(12345)  # what the process drew before must not matter, the seed must
    again = inject(get_family("babyai").build_adapter(spec), method, seed=3)
    other = inject(get_family("babyai").build_adapter(spec), method, seed=4)
    assert all(torch.equal(p, q) for p, q in zip(params, again, strict=True))
    if method == "lora":  # the only one with a random start (VeRA's projections have peft's fixed key)
        assert not all(torch.equal(p, q) for p, q in zip(params, other, strict=True))
    total = sum(p.numel() for p in policy.parameters())
    assert 0 < sum(p.numel() for p in params) < total / 10
    opt = torch.optim.SGD(params, lr=1.0)
    _logits(adapter, obs, goal).pow(2).mean().backward()
    opt.step()
    assert not torch.allclose(_logits(adapter, obs, goal), before, atol=1e-6)
    chosen = {id(p) for p in params}
    for name, p in policy.named_parameters():
        if id(p) not in chosen and name.replace(".base_layer", "") in base:
            assert torch.equal(p, base[name.replace(".base_layer", "")]), name  # the frozen weights never move


def _observations(spec, adapter):
    g = torch.Generator().manual_seed(0)
    image = torch.stack([torch.randint(0, hi, (4, 7, 7), generator=g) for hi in (11, 6, 3)], dim=-1)
    return {"image": image.numpy().astype("uint8"), "direction": torch.randint(0, 4, (4,), generator=g).numpy()}


def _logits(adapter, obs, goal):
    logits, _ = adapter.policy.step(obs["image"], obs["direction"], adapter.initial_state(4), goal)
    return logits


def test_weight_baselines_train_on_pgt_s_first_iteration_data(tmp_path: Path) -> None:
    """Equal data where the design allows: from the same policy and prompt goal, the fine-tuning
    baseline's first iteration collects PGT's episodes and draws PGT's pairs."""
    from goalbank.adapters.toy.adapter import ToyAdapter

    from goalbank.algorithm import tune
    from goalbank.bank.store import GoalBank
    from goalbank.baselines.full_finetune import finetune_stage
    from goalbank.config import TuneConfig
    from goalbank.fileio import read_json
    from goalbank.tasks import load_task

    spec = load_task("toy_right")
    over = {"rollouts": 60, "pairs": 20, "epochs": 3, "eval_episodes": 20, "val_episodes": 20, "stop_episodes": 0,
            "preflight_episodes": 0, "start_from": "prompt", "envs": 8, "stop_rule": "fixed", "iterations": 1,
            "checkpoint_select": "validation"}  # as the reproduce protocol selects
    cfg = TuneConfig.resolve(ToyAdapter(), overrides=over)
    report = tune(spec, ToyAdapter(), GoalBank(tmp_path / "bank"), cfg, run_dir=tmp_path / "run", log=lambda m: None)
    pgt_pairs = read_json(tmp_path / "run" / "iter-1" / "pairs.json")
    adapter = ToyAdapter()
    info = finetune_stage(adapter, spec, adapter.initial_goal(spec.prompt), cfg, 1e-3, 1)
    trajs, pairs = info["data"]
    assert [t.id for t in trajs] == pgt_pairs["ids"]
    assert list(pairs.chosen) == pgt_pairs["chosen"] and list(pairs.rejected) == pgt_pairs["rejected"]
    assert info["n_success"] == report.iterations[0]["n_success"]
    # both records say which epoch validation kept, not only the held-out pairs' best
    from goalbank.reproduce.runs import iteration_record

    for record in (iteration_record(info), iteration_record(report.iterations[0])):
        assert record["checkpoint_selection"]["epoch"] in {int(e) for e in record["checkpoint_selection"]["scores"]}


def test_a_report_never_mixes_in_results_of_another_budget(tmp_path: Path) -> None:
    from goalbank.reproduce.cells import CellStore
    from goalbank.reproduce.config import quick_config
    from goalbank.reproduce.experiment import Experiment
    from goalbank.reproduce.report import reproduce
    from goalbank.reproduce.runs import CELL_SCHEMA

    earlier = {"gain_table": {}, "dpo_vs_bc": {"rows": [], "verdicts": []}}  # dpo_vs_bc is not rerun below
    (tmp_path / "results.json").write_text(json.dumps({"protocol": "another-budget", "experiments": earlier}))
    fake = Experiment("gain_table", "t", "c", run=lambda runner, cells: {"rows": [], "verdicts": []}, render=lambda r: ["x"])
    done = reproduce(tmp_path, quick_config(), [fake], "test", log=lambda m: None)
    stored = json.loads((tmp_path / "results.json").read_text())
    assert stored["protocol"] == CellStore(tmp_path, {"protocol": quick_config().protocol(), "schema": CELL_SCHEMA}).protocol
    assert done["results"] == {"gain_table": {"rows": [], "verdicts": [], "compute_s": 0.0}}
    assert "dpo_vs_bc" not in stored["experiments"]  # the other budget's result was dropped, not kept


def test_a_partial_report_names_what_has_not_run_and_sums_every_session_s_compute(tmp_path: Path) -> None:
    from goalbank.reproduce.config import quick_config
    from goalbank.reproduce.experiment import Experiment
    from goalbank.reproduce.report import reproduce

    def run(runner, cells):  # two timed runs (one read back from an "earlier session"), one untimed
        for i in range(2):
            cells.get(("run", i), lambda i=i: {"seconds": 1800.0 * (i + 1)})
        cells.get(("untimed",), lambda: {"score": 1.0})
        return {"rows": [], "verdicts": []}  # what the real gain table renders when empty

    fake = Experiment("gain_table", "t", "c", run=run, render=lambda r: ["x"])
    reproduce(tmp_path, quick_config(), [fake], "test", log=lambda m: None)
    first = json.loads((tmp_path / "results.json").read_text())["wall_s"]["gain_table"]
    reproduce(tmp_path, quick_config(), [fake], "test", log=lambda m: None)  # resumed: the same cells count once
    assert json.loads((tmp_path / "results.json").read_text())["wall_s"]["gain_table"] == first  # a read-back keeps it
    report = (tmp_path / "report.md").read_text()
    assert f"gain_table {first:.0f} s" in report
    assert "summed over 2 runs" in report and "1.5 run-hours (each run's wall time) (per experiment" in report and "gain_table 1.5" in report
    not_run = re.search(r"\*\*Not run yet:\*\* (.*)\. Their claims", report).group(1)
    assert "`gain_table`" not in not_run and "`dpo_vs_bc`" in not_run and "`multitask`" in not_run


def test_an_experiment_only_ever_read_back_has_no_wall_time_rather_than_0_s(tmp_path: Path) -> None:
    from goalbank.reproduce.cells import CellStore
    from goalbank.reproduce.config import quick_config
    from goalbank.reproduce.experiment import Experiment
    from goalbank.reproduce.report import reproduce
    from goalbank.reproduce.runs import CELL_SCHEMA

    store = CellStore(tmp_path / "cells", {"protocol": quick_config().protocol(), "schema": CELL_SCHEMA})
    store.get(("run", 0), lambda: {"seconds": 60.0})  # finished by a session whose results.json is gone
    fake = Experiment("gain_table", "t", "c", run=lambda runner, cells: (cells.get(("run", 0), dict), {"rows": [], "verdicts": []})[1],
                      render=lambda r: ["x"])
    reproduce(tmp_path, quick_config(), [fake], "test", log=lambda m: None)
    assert json.loads((tmp_path / "results.json").read_text())["wall_s"] == {}
    assert "gain_table not recorded" in (tmp_path / "report.md").read_text()


WORKER = """
import json, sys, time
from pathlib import Path
from goalbank.reproduce.config import quick_config
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.report import reproduce

def experiment(name, shared):
    def run(runner, cells):
        keys = [(name, i) for i in range(4)] + [shared]  # `shared` is also another experiment's cell
        return {"values": [cells.get(k, lambda k=k: (time.sleep(0.5), {"v": list(k)})[1])["v"] for k in keys],
                "verdicts": []}
    return Experiment(name, name, "claim", run=run, render=lambda r: ["row"])

exps = [experiment("fake_a", ("fake_c", 0)), experiment("fake_b", ("fake_a", 0)), experiment("fake_c", ("fake_b", 0))]
done = reproduce(Path(sys.argv[1]), quick_config(), exps, "test", log=lambda m: None, poll_s=0.2)
print(json.dumps(done["computed"]))
"""


def two_workers(script: str, folder: Path) -> list[list[str]]:
    """Run `script` (a reproduce worker) as two real processes on `folder`; each one's computed cells."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    workers = [subprocess.Popen([sys.executable, "-c", script, str(folder)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    outs = [w.communicate(timeout=300) for w in workers]
    assert all(w.returncode == 0 for w in workers), [err[-2000:] for _, err in outs]
    return [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]


def test_two_workers_sharing_a_folder_compute_each_cell_once_and_both_finish(tmp_path: Path) -> None:
    """Two real processes on one report folder: cells are claimed (flock), an experiment that
    meets the other worker's cell waits its turn, and results.json ends with every experiment."""
    computed = two_workers(WORKER, tmp_path)
    every = sorted(f"{n}-{i}" for n in ("fake_a", "fake_b", "fake_c") for i in range(4))
    assert sorted(computed[0] + computed[1]) == every  # each cell once, by one of them
    assert computed[0] and computed[1]  # and both did some of the work
    results = json.loads((tmp_path / "results.json").read_text())["experiments"]
    assert set(results) == {"fake_a", "fake_b", "fake_c"}
    assert results["fake_b"]["values"][-1] == ["fake_a", 0]


ONE_EXPERIMENT = """
import json, sys, time
from pathlib import Path
from goalbank.reproduce.config import quick_config
from goalbank.reproduce.experiment import Experiment
from goalbank.reproduce.report import reproduce

def run(runner, cells):
    return {"values": [cells.get(("only", i), lambda i=i: (time.sleep(0.8), {"v": i})[1])["v"]
                       for i in runner.ordered(tuple(range(8)))], "verdicts": []}

exp = Experiment("only", "only", "claim", run=run, render=lambda r: ["row"])
done = reproduce(Path(sys.argv[1]), quick_config(), [exp], "test", log=lambda m: None, poll_s=0.2)
print(json.dumps(done["computed"]))
"""


def test_a_worker_left_with_only_a_held_experiment_helps_with_its_cells_from_the_other_end(tmp_path: Path) -> None:
    """The last experiment is not one core's work: the worker that does not hold it computes its
    cells from the far end, each cell once, and the holder reports them in its own order."""
    computed = two_workers(ONE_EXPERIMENT, tmp_path)
    assert sorted(computed[0] + computed[1]) == sorted(f"only-{i}" for i in range(8))  # each cell once
    helper = min(computed, key=lambda c: "only-0" in c)  # the holder starts at cell 0, the helper at 7
    assert helper and "only-7" in helper and "only-0" not in helper
    results = json.loads((tmp_path / "results.json").read_text())["experiments"]
    assert results["only"]["values"] == list(range(8))  # the holder's order, not the helper's


def test_config_json_keeps_the_command_that_made_the_folder_and_lists_every_later_one(tmp_path: Path) -> None:
    from goalbank.reproduce.config import ReproduceConfig, quick_config
    from goalbank.reproduce.report import record_config

    path, full = tmp_path / "config.json", ReproduceConfig()
    for command in ("goalbank reproduce --workers 2", "goalbank reproduce --only continual", "goalbank reproduce --workers 2"):
        record_config(path, full, command)
    config = json.loads(path.read_text())
    assert config["command"] == "goalbank reproduce --workers 2"  # a re-render does not replace it
    assert config["commands"] == ["goalbank reproduce --workers 2", "goalbank reproduce --only continual"]
    before = torch.get_num_threads()
    try:  # a process on another thread count joins the list: an exact rerun needs each count used
        torch.set_num_threads(before + 1)
        record_config(path, full, "goalbank reproduce --workers 2")
    finally:
        torch.set_num_threads(before)
    config = json.loads(path.read_text())
    assert config["torch_threads"] == [before, before + 1] and config["torch"] == torch.__version__
    record_config(path, quick_config(), "goalbank reproduce --quick")  # another budget starts afresh
    config = json.loads(path.read_text())
    assert config["commands"] == ["goalbank reproduce --quick"] and config["config"]["quick"] is True
    assert config["torch_threads"] == [before]


@pytest.mark.processes
def test_a_cell_another_live_process_holds_is_busy_until_that_process_dies(tmp_path: Path) -> None:
    from goalbank.reproduce.cells import CellBusy, CellStore

    cells = CellStore(tmp_path, {"budget": 1})
    lock = cells.path("gain", 0).with_suffix(".lock")
    lock.parent.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], "
                               "os.O_RDWR | os.O_CREAT); fcntl.flock(fd, fcntl.LOCK_EX); print('held', flush=True); "
                               "time.sleep(120)", str(lock)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"  # type: ignore[union-attr]
        calls = []
        with pytest.raises(CellBusy, match="gain-0"):
            cells.get(("gain", 0), lambda: calls.append(1) or {"v": 1})
        assert not calls and not cells.path("gain", 0).exists()
    finally:
        holder.kill()
        holder.wait()
    assert cells.get(("gain", 0), lambda: {"v": 2}) == {"v": 2}  # the kernel dropped the dead holder's lock
    assert cells.computed == ["gain-0"]


@pytest.mark.processes
@pytest.mark.parametrize("sigint", ["default", "ignored"])  # "ignored": a shell script's background job (`cmd &`)
def test_stopping_the_command_stops_its_other_workers(tmp_path: Path, sigint: str) -> None:
    """SIGTERM to `goalbank reproduce --workers 2` unwinds as Ctrl-C does: no worker outlives it,
    also where the command was started with SIGINT ignored."""
    import signal
    import time

    out = tmp_path / "report"
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1")
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint == "ignored" else None
    parent = subprocess.Popen([sys.executable, "-m", "goalbank.cli.app", "reproduce", "--quick", "--workers", "2",
                               "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                              preexec_fn=ignore)  # fmt: skip

    def workers() -> list[int]:
        pids = []
        for proc in Path("/proc").iterdir():
            try:
                cmd = (proc / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if proc.name.isdigit() and int(proc.name) != parent.pid and str(out).encode() in cmd and b"reproduce" in cmd:
                pids.append(int(proc.name))
        return pids

    log, deadline = out / "workers" / "worker-2.log", time.time() + 120
    try:
        while not (log.exists() and log.stat().st_size) and time.time() < deadline:  # the worker is at work
            time.sleep(0.2)
        assert workers(), "the second worker never started"
        parent.send_signal(signal.SIGTERM)
        try:
            parent.communicate(timeout=300)
        except subprocess.TimeoutExpired:  # say where it was stuck: the CLI prints its stacks on SIGUSR1
            parent.send_signal(signal.SIGUSR1)
            time.sleep(5)
            parent.kill()
            _, err = parent.communicate()
            pytest.fail(f"still running 300 s after SIGTERM; its stacks:\n{err.decode(errors='replace')[-6000:]}")
        assert parent.returncode != 0
        assert not workers()
    finally:  # a failure leaves nothing running
        for pid in [parent.pid, *workers()]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize(
    ("grid", "scores", "added"),
    [
        ((1e-3, 3e-3, 1e-2), {1e-3: 0.1, 3e-3: 0.5, 1e-2: 0.2}, []),  # chosen inside: the grid as it is
        ((1e-3, 3e-3, 1e-2), {1e-3: 0.1, 3e-3: 0.2, 1e-2: 0.3, 3e-2: 0.25}, [3e-2]),  # one step up, then inside
        ((1e-3, 3e-3, 1e-2), {1e-3: 0.1, 3e-3: 0.2, 1e-2: 0.3, 3e-2: 0.4, 9e-2: 0.5}, [3e-2, 9e-2]),  # at most 2
        ((1e-5, 1e-4, 1e-3), {1e-5: 0.9, 1e-4: 0.5, 1e-3: 0.1, 1e-6: 0.8}, [1e-6]),  # and down
        ((3e-3,), {3e-3: 0.5}, []),  # one point has no edge to step past
    ],
)
def test_a_learning_rate_sweep_steps_past_an_edge_it_chooses(grid, scores, added) -> None:
    from goalbank.reproduce.runs import best_of_sweep, lr_sweep

    calls: list[float] = []

    def run_at(lr: float) -> dict[str, float]:
        calls.append(lr)
        return {"lr": lr, "sweep_score": scores[lr]}

    runs = lr_sweep(run_at, grid)
    assert calls == [*sorted(grid), *added]  # each rate run once, the grid first
    assert [r["lr"] for r in runs] == sorted(calls)
    assert best_of_sweep(runs)["sweep_score"] == max(scores[lr] for lr in calls)
    calls.clear()  # a helper walks the grid from its top rate, to the same runs and choice
    assert lr_sweep(run_at, grid, reverse=True) == runs and calls == [*sorted(grid, reverse=True), *added]


def test_every_loss_sweeps_its_learning_rate_then_its_own_parameter_at_the_chosen_rate() -> None:
    """The ablation's two-step sweep: 3 rates at the middle point (and one step past the edge it
    chose), then 3 points at the best rate (6 distinct runs), each choice by the sweep score alone."""
    from goalbank.reproduce.config import ReproduceConfig
    from goalbank.reproduce.experiments.loss_ablation import sweep

    calls: list[tuple[float, float]] = []

    class FakeRunner:
        cfg = dataclasses.replace(ReproduceConfig(), goal_lrs=(1e-3, 3e-3, 1e-2))
        reverse = False

        def goal_cell(self, cells, task, seed, loss, iterations, lr, ipo_tau):
            assert loss == "ipo" and iterations == 1
            calls.append((lr, ipo_tau))
            score = {1e-3: 0.2, 3e-3: 0.1, 1e-2: 0.3, 3e-2: 0.25}[lr] + {0.05: 0.0, 0.3: 0.01, 1.0: 0.05}[ipo_tau]
            return {"lr": lr, "sweep_score": score, "stages": {"prompt": {"id": [0.0]}, "iter1": {"id": [float(lr)]}}}

    points = [{"ipo_tau": t} for t in (0.05, 0.3, 1.0)]
    out = sweep(FakeRunner(), None, "t", 0, "ipo", points)
    assert calls[:4] == [(1e-3, 0.3), (3e-3, 0.3), (1e-2, 0.3), (3e-2, 0.3)]  # the rate at the middle point
    assert calls[4:] == [(1e-2, 0.05), (1e-2, 0.3), (1e-2, 1.0)] and len(set(calls)) == 6  # then the point at 1e-2
    assert out["chosen"] == {"lr": 1e-2, "ipo_tau": 1.0} and out["final"] == {"id": [1e-2]}
    assert [lr for lr, _ in out["lr_sweep"]] == [1e-3, 3e-3, 1e-2, 3e-2] and out["lr_sweep_at"] == {"ipo_tau": 0.3}


def test_robustness_tunes_every_prompt_on_every_seed_against_the_validation_best_prompt() -> None:
    """From a poor phrasing one seed's outcome is no evidence: every (prompt, seed) is a run, and
    each is set against the best prompt (chosen on sweep seeds, never eval seeds) of its own seed."""
    from goalbank.reproduce.config import ReproduceConfig
    from goalbank.reproduce.experiments.prompt_robustness import run

    calls: list[tuple[str, int]] = []
    sweep = {"good": 0.9, "poor": 0.1}

    class FakeRunner:
        cfg = ReproduceConfig(seeds=(0, 1), robustness={"t": ("poor", "good")})
        ordered = staticmethod(tuple)

        def goal_cell(self, cells, task, seed, prompt):
            calls.append((prompt, seed))
            start = {"good": 0.8, "poor": 0.0}[prompt] + seed  # eval seeds: the sweep alone picks "good"
            return {"prompt": prompt, "stages": {"prompt": {"id": [start] * 4}, "iter1": {"id": [start + 0.5] * 4}}}

        def prompt_sweep_cell(self, cells, task, prompt):
            return sweep[prompt]

        def canonical_cell(self, cells, task):
            return {"id": [1.0] * 4}

    out = run(FakeRunner(), None)
    assert sorted(calls) == [("good", 0), ("good", 1), ("poor", 0), ("poor", 1)]
    rows = {(r["prompt"], r["seed"]): r for r in out["rows"]}
    assert all(r["best_prompt"] == "good" for r in rows.values())
    assert rows[("poor", 1)]["vs_best_prompt"]["id"]["mean"] == pytest.approx(1.5 - 1.8)  # seed 1's best start
    assert rows[("good", 0)]["vs_best_prompt"]["id"]["mean"] == pytest.approx(0.5)
    assert len(out["rows"]) == 4


def test_a_verdict_pools_its_cells_differences() -> None:
    cells = [{"mean": 0.1, "lo": 0.0, "hi": 0.2}, {"mean": -0.1, "lo": -0.2, "hi": 0.0}]
    p = verdict("claim", cells, kind="matches").pooled
    assert p["mean"] == pytest.approx(0.0) and p["cells"] == 2
    assert p["hi"] - p["lo"] == pytest.approx(0.2 * 2**0.5 / 2, rel=1e-6)  # each CI's SE, combined, over 2
    assert verdict("claim", []).pooled is None


def test_continual_differences_are_paired_on_the_evaluation_episodes() -> None:
    from goalbank.reproduce.experiments.continual import against_pgt

    ones, zeros, half = [1.0] * 10, [0.0] * 10, [1.0, 0.0] * 5
    # R[stage][task]: NCL learns a then b and forgets half of a; PGT learns both and keeps them
    ncl = {"tasks": ["a", "b"], "matrix": {"id": [[ones, zeros], [half, ones]]}}
    pgt = {"tasks": ["a", "b"], "matrix": {"id": [[ones, zeros], [ones, ones]]}}
    out = against_pgt({"ncl": ncl, "pgt": pgt}, "ncl", "id")
    assert out["forgetting"]["a"]["mean"] == pytest.approx(0.5) and out["forgetting"]["a"]["lo"] > 0
    assert out["final_average"]["mean"] == pytest.approx(0.25)  # (1 + 1)/2 - (0.5 + 1)/2
    assert set(out["forgetting"]) == {"a"}  # the last task has no later stage to forget in


def test_a_grown_grid_keeps_the_finished_runs_and_a_new_budget_does_not() -> None:
    """The cells' folder is keyed by the shared budget alone: each cell's key names its own task,
    seed, method and hyperparameters, so adding a grid point or a task later reuses every run."""
    from dataclasses import replace

    from goalbank.reproduce.cells import CellStore
    from goalbank.reproduce.config import ReproduceConfig
    from goalbank.reproduce.runs import CELL_SCHEMA

    def folder(cfg: ReproduceConfig) -> str:
        return CellStore(Path("cells"), {"protocol": cfg.protocol(), "schema": CELL_SCHEMA}).protocol

    base = ReproduceConfig()
    grown = replace(base, cl_strengths=(*base.cl_strengths, 1000.0), tasks=(*base.tasks, "pickup_red_key"))
    assert folder(grown) == folder(base)
    assert folder(replace(base, eval_episodes=500)) != folder(base)
    assert folder(replace(base, sweep_episodes=300)) != folder(base)


def test_the_peft_table_labels_each_column_by_its_method_even_read_back_from_json() -> None:
    """results.json is written with sorted keys (bitfit, lora, vera): the columns must follow the
    methods' names, not the dict's order (they were swapped once)."""
    from goalbank.reproduce.experiments.peft_baselines import render

    def method(value: float, parameters: int) -> dict:
        return {"final": {"id": [value] * 4}, "lr": 1e-3, "parameters": parameters, "sweep": {"0.001": value}}

    row = {"task": "t", "seed": 0, "prompt": {"id": [0.0] * 4}, "pgt": {"id": [1.0] * 4}, "pgt_lr": 3e-3,
           "pgt_parameters": 384, "pgt_sweep": {"0.003": 1.0},
           "methods": {"lora": method(0.25, 49720), "bitfit": method(0.5, 1415), "vera": method(0.75, 1799)}}  # fmt: skip
    fresh = render({"rows": [row]})
    read_back = render(json.loads(json.dumps({"rows": [row]}, sort_keys=True)))
    assert read_back == fresh
    header, _, values = (line.split(" | ") for line in fresh[:3])
    assert values[header.index("LoRA")].startswith("0.250") and values[header.index("BitFit")].startswith("0.500")
    assert "LoRA 49,720, BitFit 1,415, VeRA 1,799, PGT 384." in "\n".join(fresh)


def test_continual_reports_every_sweep_point_the_paper_s_final_table_and_a_final_average_verdict(monkeypatch) -> None:
    """Run and render on synthetic sequences, read back as from results.json (sorted keys): tasks keep
    their sequence order, each sweep point's forgetting is shown with the chosen one marked, and PGT's
    final average is tested against each baseline as well as its forgetting."""
    from types import SimpleNamespace

    from goalbank.reproduce.experiments import continual

    tasks, n = ["zeta", "alpha", "mid"], 40
    ones, zeros, half = [1.0] * n, [0.0] * n, [1.0, 0.0] * (n // 2)

    def sequence(method: str, lr: float, strength: float | None, forgets: bool, score: float) -> dict:
        last = ones if method == "pgt" else zeros  # the weight methods never learn the last task
        learned = [[ones, zeros, zeros], [half if forgets else ones, ones, zeros], [half if forgets else ones, ones, last]]
        return {"method": method, "tasks": tasks, "lr": lr, "strength": strength, "sweep_score": score,
                "matrix": {"id": learned, "ood": learned}}

    def weights(runner, cells, seed, method, lr, strength):  # NCL: best at 1e-5, forgets at 1e-4; λ 1 is the regularisers' best
        score = (lr == 1e-5) * 0.4 + 0.5 if method == "ncl" else (strength == 1.0) * 0.4 + 0.5
        return sequence(method, lr, strength, forgets=method == "ncl" and lr == 1e-4, score=score)

    def pgt(runner, cells, seed, lr):  # best at 3e-3, inside its grid
        return sequence("pgt", lr, None, False, 1.0 - abs(math.log10(lr / 3e-3)))

    monkeypatch.setattr(continual, "pgt_cell", pgt)
    monkeypatch.setattr(continual, "weights_cell", weights)
    cfg = SimpleNamespace(seeds=(0,), goal_lrs=(1e-3, 3e-3, 1e-2), weight_lrs=(1e-5, 1e-4, 1e-3), cl_strengths=(0.1, 1.0, 10.0))
    result = json.loads(json.dumps(continual.run(SimpleNamespace(cfg=cfg, ordered=tuple, reverse=False), None), sort_keys=True))
    text = "\n".join(continual.render(result))
    assert "PGT lr 0.003, NCL lr 1e-05; EWC λ 1, ER λ 1, KD λ 1 (at NCL's rate)" in text
    assert "zeta 0.500 ±" in text and "| NCL | lr 0.0001 | id | zeta 0.500" in text  # NCL's forgetting at an unchosen rate
    assert "| NCL | lr 1e-05 (chosen) | id | zeta 0.000 ±0.000; alpha 0.000 ±0.000 |" in text
    assert text.index("zeta 0.000") < text.index("alpha 0.000")  # the sequence's order, not the alphabet's
    assert "| mid | id | 1.000 ±0.044 | 0.000 ±0.044 |" in text and "| average | id | 1.000 ±0.016 | 0.667 ±" in text
    labels = {v["claim"]: v["label"] for v in result["verdicts"]}
    assert labels["PGT forgets less than NCL"] == "not reproduced"  # the chosen NCL rate forgets nothing here
    assert [v for c, v in labels.items() if c.startswith("PGT's final average beats NCL")] == ["reproduced"]


def test_the_multitask_report_has_the_paper_s_table_per_seed_with_a_paired_average() -> None:
    """The paper's MTL table puts each task on a row with both splits' four methods side by side and
    compares aggregates; read back from results.json (sorted keys) the columns keep their methods."""
    from goalbank.reproduce.experiments.multitask import render

    def row(task: str, pgt: list[float]) -> dict:
        return {"task": task, "seed": 0, "pretrained": {"id": [0.0] * 4, "ood": [0.0] * 4},
                "ensemble": {"id": [0.25] * 4, "ood": [0.25] * 4}, "ensemble_lr": 1e-4,
                "mtl": {"id": [0.5] * 4, "ood": [0.5] * 4}, "mtl_lr": 1e-4, "pgt": {"id": pgt, "ood": pgt}, "pgt_lr": 1e-2,
                "sweeps": {}}  # fmt: skip

    result = {"rows": [row("zeta", [1.0] * 4), row("alpha", [0.0, 0.0, 1.0, 1.0])], "mtl_sweeps": {}}
    text = render(json.loads(json.dumps(result, sort_keys=True)))
    header = text[2].split(" | ")
    zeta, alpha, average = (line.split(" | ") for line in text[4:7])
    assert zeta[0] == "| zeta" and alpha[0] == "| alpha" and average[0] == "| average"  # the run's order
    assert zeta[header.index("id MTL")].startswith("0.500") and zeta[header.index("ood ensemble")].startswith("0.250")
    assert average[header.index("id PGT")].startswith("0.750")  # the tasks' episodes pooled
    assert "Average, paired: PGT − MTL id +0.250 [" in text[8] and "PGT − ensemble id +0.500 [" in text[8]


def test_an_mtl_run_cut_short_resumes_from_its_last_iteration_with_the_uninterrupted_result(tmp_path, monkeypatch) -> None:
    """An MTL cell is about an hour; a stop mid-run used to lose all of it. Cut after iteration 1,
    the next attempt runs only iteration 2 and ends where an uninterrupted run ends."""
    from goalbank.reproduce.cells import CellStore
    from goalbank.reproduce.config import quick_config
    from goalbank.reproduce.experiments import multitask
    from goalbank.reproduce.progress import progress_path
    from goalbank.reproduce.runs import Runner

    cfg = dataclasses.replace(quick_config(), multitask_tasks=("toy_right", "toy_left"), iterations=2)
    runner = Runner(cfg, None, lambda *a: None)
    whole = multitask.mtl_run(runner, 0, 1e-3)
    iteration, calls = multitask.multitask_iteration, []

    def cut_after_first(*args, **kwargs):
        calls.append(args[5])  # the iteration number
        if len(calls) == 2:
            raise KeyboardInterrupt  # the session's stop
        return iteration(*args, **kwargs)

    monkeypatch.setattr(multitask, "multitask_iteration", cut_after_first)
    cells = CellStore(tmp_path / "cells", {"protocol": cfg.protocol()})
    with pytest.raises(KeyboardInterrupt):
        multitask.mtl_cell(runner, cells, 0, 1e-3)
    saved = list((tmp_path / "cells").rglob("*.progress.safetensors"))
    assert len(saved) == 1 and not list((tmp_path / "cells").rglob("mtl-*.json"))
    calls.clear()
    monkeypatch.setattr(multitask, "multitask_iteration", lambda *a, **k: calls.append(a[5]) or iteration(*a, **k))
    resumed = multitask.mtl_cell(runner, cells, 0, 1e-3)
    assert calls == [2]  # iteration 1 came from the saved progress
    assert not saved[0].exists() and saved[0] == progress_path(next((tmp_path / "cells").rglob("mtl-*.json")))

    def same(result: dict) -> dict:
        return {k: v for k, v in json.loads(json.dumps(result, default=str)).items() if k != "seconds"}

    assert same(resumed) == same(whole)


def test_a_progress_file_from_another_policy_is_a_clear_error_that_loads_nothing(tmp_path) -> None:
    """Resuming from another policy's weights would be a different run, or a traceback. A wider
    input leaves every other layer loadable, which torch would have loaded; an extra module adds keys."""
    import torch
    from goalbank.adapters.toy.adapter import ToyAdapter
    from goalbank.adapters.toy.configuration_toy import ToyPolicyConfig
    from goalbank.adapters.toy.modeling_toy import ToyPolicy

    from goalbank.reproduce.progress import ProgressMismatchError, load_progress, save_progress

    class TwoPolicies(ToyAdapter):
        def modules(self):
            return [self.policy, ToyPolicy(ToyPolicyConfig(seed=1))]

    saved = tmp_path / "cell.progress.safetensors"
    save_progress(saved, ToyAdapter(ToyPolicyConfig(seed=2)), {"outcomes": ["improved"]})
    for other in (ToyAdapter(ToyPolicyConfig(max_length=32)), TwoPolicies()):
        before = [t.clone() for m in other.modules() for t in m.state_dict().values()]
        with pytest.raises(ProgressMismatchError, match="different policy") as e:
            load_progress(saved, other)
        assert "delete that file" in str(e.value)
        after = [t for m in other.modules() for t in m.state_dict().values()]
        assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))  # nothing loaded
    assert load_progress(saved, ToyAdapter()) == {"outcomes": ["improved"]}


def test_a_significant_difference_never_prints_a_bound_that_reads_as_zero() -> None:
    assert diff_text({"mean": 0.008, "lo": 0.0004, "hi": 0.016}) == "+0.0080 [+0.0004, +0.0160]"
    assert diff_text({"mean": -0.01, "lo": -0.02, "hi": -0.00002}) == "-0.01000 [-0.02000, -0.00002]"
    assert diff_text({"mean": 0.004, "lo": -0.004, "hi": 0.012}) == "+0.004 [-0.004, +0.012]"  # noise: 3 decimals
    assert diff_text({"mean": 0.05, "lo": 0.02, "hi": 0.08}) == "+0.050 [+0.020, +0.080]"
