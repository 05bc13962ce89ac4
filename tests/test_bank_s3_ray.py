"""One Ray cluster shape, run for real: a head node and a second node (separate `ray start`
processes on this machine), two `goalbank tune` jobs spread over them, one S3 bank."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from goalbank.bank.store import GoalBank
from tests.s3_support import free_port

pytestmark = [pytest.mark.s3, pytest.mark.processes]  # a Ray cluster's worker processes
ROOT = Path(__file__).resolve().parents[1]


def test_tuning_jobs_on_two_ray_nodes_write_to_one_s3_bank(s3_env, tmp_path: Path) -> None:
    ray = shutil.which("ray", path=str(Path(sys.executable).parent))
    if ray is None:
        pytest.skip("the ray extra is not installed")
    url = f"s3://{s3_env.new_bucket()}/team"
    port = free_port()
    # RAY_AUTH_MODE: on some machines Ray 2.61 turns token authentication on and `ray start`
    # refuses without a token; this throwaway two-node cluster on one machine runs without one
    env = {**os.environ, **s3_env.env(), "RAY_USAGE_STATS_ENABLED": "0", "GOALBANK_RUNS": str(tmp_path / "runs"),
           "PYTHONPATH": str(ROOT), "RAY_AUTH_MODE": "disabled"}
    common = ["--num-cpus=1", "--disable-usage-stats"]
    try:
        subprocess.run([ray, "start", "--head", f"--port={port}", "--include-dashboard=false", *common],
                       env=env, check=True, capture_output=True, timeout=180)
        subprocess.run([ray, "start", f"--address=127.0.0.1:{port}", *common],
                       env=env, check=True, capture_output=True, timeout=180)
        r = subprocess.run([sys.executable, "-m", "tests.ray_tune_jobs", f"127.0.0.1:{port}", url, "2"],
                           cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    finally:
        subprocess.run([ray, "stop", "--force"], env=env, capture_output=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    jobs = [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]
    assert len(jobs) == 2 and all(j["rc"] == 0 for j in jobs), [j["stderr"] for j in jobs]
    assert len({j["node"] for j in jobs}) == 2  # one job on each node
    bank = GoalBank(url)
    tuned = [sorted(v for v in j["versions"][1:] if v) for j in jobs]  # each job's iteration versions
    assert all(tuned) and not set(tuned[0]) & set(tuned[1])  # racing writers never share a number
    everything = {v for j in jobs for v in j["versions"] if v}  # the prompt's goal may be one shared version
    assert sorted(everything) == bank.versions("toy_right") == list(range(1, len(everything) + 1))
    assert bank.verify().ok
