"""The bank on a real S3-compatible server (moto's standalone server, started by the fixtures):
URL forms, many writer processes, crashes, a stopped server, injected 5xx errors, a server
without conditional writes, clear errors, bundles both ways, the deployment cache, and
writers in a Ray cluster. The bank's contract suite itself runs on S3 through `backend_bank`."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch

from goalbank.bank.store import GoalBank
from goalbank.errors import ConflictError, GoalbankError, NotFoundError, StorageUnavailableError
from tests.bank_writer import kill_after_lines, release_together, spawn_writer
from tests.conftest import put_goal, run_cli
from tests.s3_support import FaultProxy, MotoServer

pytestmark = [pytest.mark.s3, pytest.mark.processes]  # writer processes, a stopped server
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def url(s3_env) -> str:
    return f"s3://{s3_env.new_bucket()}/team/bank"


def test_the_url_works_for_goalbank_and_every_command(url: str, tmp_path: Path) -> None:
    bank = GoalBank(url)
    assert bank.location == url and bank.root is None
    put_goal(bank, seed=1)
    put_goal(bank, seed=2)
    assert run_cli("tag", "obsidian:v1", "prod", "--bank", url).returncode == 0
    for args in (("list",), ("show", "obsidian@prod"), ("history", "obsidian"), ("verify",)):
        r = run_cli(*args, "--bank", url)
        assert r.returncode == 0, r.stderr
    r = run_cli("list", "--json", env={"GOALBANK_HOME": url})  # GOALBANK_HOME=s3://... too
    assert r.returncode == 0 and '"obsidian"' in r.stdout
    assert GoalBank(url).aliases("obsidian") == {"prod": 1}


def test_racing_writer_processes_give_distinct_versions_with_no_gap(url: str) -> None:
    """Four writer processes racing conditional creates on one task: every put lands once, no
    version number is lost or taken twice, every alias move is logged. The twin of
    benchmarks/s3_writers.py (8 processes x 25 puts, results in benchmarks/results/s3_writers.txt):
    4 x 6 still races: a start barrier releases all four at once, after their imports."""
    procs = [spawn_writer(url, "obsidian", 6, 64, tag_every=2, name=f"w{k}", wait_for_go=True) for k in range(4)]
    release_together(procs)
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-1500:] for o in outs]
    bank = GoalBank(url)
    reported = sorted(int(x) for out, _ in outs for x in out.split() if x.isdigit())
    assert reported == list(range(1, 25)) == bank.versions("obsidian")  # no gap, none lost
    writers: dict[str, list[int]] = {}
    for info in bank.infos("obsidian"):
        writers.setdefault(info.meta.provenance["writer"], []).append(info.meta.provenance["i"])
    assert {w: sorted(i) for w, i in writers.items()} == {f"w{k}": list(range(6)) for k in range(4)}
    assert [e.seq for e in bank.events("obsidian")] == list(range(1, 13))  # 4 x 3 alias moves, all logged
    assert bank.verify().ok


def test_compare_and_swap_races_across_processes_have_exactly_one_winner(url: str) -> None:
    bank = GoalBank(url)
    for i in range(8):
        put_goal(bank, seed=i)
    code = (
        "import sys; from goalbank.bank.store import GoalBank; from goalbank.errors import ConflictError\n"
        "b = GoalBank(sys.argv[1])\n"
        "try:\n    b.tag(f'obsidian:v{sys.argv[2]}', 'prod', expected=None); print('won')\n"
        "except ConflictError:\n    print('lost')\n"
    )
    procs = [subprocess.Popen([sys.executable, "-c", code, url, str(k + 1)], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in range(8)]
    outs = [p.communicate(timeout=300)[0].strip() for p in procs]
    assert sorted(outs) == ["lost"] * 7 + ["won"]
    (event,) = bank.events("obsidian")
    assert event.old is None and bank.aliases("obsidian") == {"prod": outs.index("won") + 1}
    with pytest.raises(ConflictError, match="as expected; nothing changed"):
        bank.tag("obsidian:v1", "prod", expected=None)


def test_sigkill_mid_put_leaves_no_visible_partial_version(url: str) -> None:
    for k in range(5):
        p = spawn_writer(url, "big", -1, 1_000_000, tag_every=2)  # 4 MB a version: kills land mid-upload
        reported = kill_after_lines(p, 1 + k % 3)  # right after a stored version or alias move
        bank = GoalBank(url)
        report = bank.verify()
        assert report.ok, report.problems
        versions = bank.versions("big")
        assert versions == list(range(1, len(versions) + 1)) and versions[-1] >= reported
        for v in versions:
            assert bank.get(f"big:v{v}").goal.shape == (1_000_000,)
    assert len(GoalBank(url).versions("big")) >= 2


def test_a_stopped_server_gives_a_clear_error_then_works_again(tmp_path: Path, monkeypatch) -> None:
    server = MotoServer().start()
    try:
        for k, v in {**server.env(), "GOALBANK_S3_TIMEOUT": "1", "GOALBANK_S3_MAX_ATTEMPTS": "2"}.items():
            monkeypatch.setenv(k, v)
        url = f"s3://{server.new_bucket()}/b"
        put_goal(GoalBank(url))
        os.kill(server.proc.pid, signal.SIGSTOP)  # the server stops answering: a network timeout
        try:
            r = run_cli("list", "--bank", url)
            assert r.returncode == 2 and "cannot reach the S3 endpoint" in r.stderr and "Traceback" not in r.stderr
            assert "GOALBANK_S3_MAX_ATTEMPTS" in r.stderr
        finally:
            os.kill(server.proc.pid, signal.SIGCONT)
        r = run_cli("list", "--bank", url)
        assert r.returncode == 0 and "obsidian" in r.stdout
        server.stop()  # now it is gone: connection refused, the same clear error
        r = run_cli("show", "obsidian", "--bank", url)
        assert r.returncode == 2 and "cannot reach the S3 endpoint" in r.stderr and "Traceback" not in r.stderr
        server.start()  # moto keeps its buckets in memory: after a restart the bucket is gone
        r = run_cli("show", "obsidian", "--bank", url)
        assert r.returncode == 2 and "does not exist" in r.stderr and "aws s3 mb" in r.stderr
    finally:
        server.stop()


def test_injected_5xx_errors_are_retried_with_a_bound(s3_env, monkeypatch) -> None:
    proxy = FaultProxy(s3_env.port)
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.url)
        monkeypatch.setenv("GOALBANK_S3_MAX_ATTEMPTS", "4")
        url = f"s3://{s3_env.new_bucket()}/b"
        bank = GoalBank(url)
        put_goal(bank)
        proxy.fail_next, before = 3, proxy.requests
        put_goal(bank, seed=1)  # three 503s, then success on the fourth attempt
        assert bank.versions("obsidian") == [1, 2] and proxy.fail_next == 0
        proxy.fail_next, before = 1000, proxy.requests
        with pytest.raises(StorageUnavailableError, match="SlowDown"):
            bank.versions("obsidian")
        assert proxy.requests - before == 4  # exactly GOALBANK_S3_MAX_ATTEMPTS attempts, then a clear error
        proxy.fail_next = 0
        assert GoalBank(url).versions("obsidian") == [1, 2]  # nothing half-written
    finally:
        proxy.close()


def test_credentials_bucket_and_permission_errors_are_clear(s3_env, tmp_path: Path, monkeypatch) -> None:
    url = f"s3://{s3_env.new_bucket()}/b"
    put_goal(GoalBank(url))
    no_creds = {"AWS_ACCESS_KEY_ID": "", "AWS_SECRET_ACCESS_KEY": "", "AWS_SHARED_CREDENTIALS_FILE": str(tmp_path / "no"),
                "AWS_CONFIG_FILE": str(tmp_path / "no"), "AWS_EC2_METADATA_DISABLED": "true"}
    r = run_cli("list", "--bank", url, env=no_creds)
    assert r.returncode == 2 and "no usable AWS credentials" in r.stderr and "AWS_PROFILE" in r.stderr
    assert "Traceback" not in r.stderr
    r = run_cli("list", "--bank", "s3://no-such-bucket-here/b")
    assert r.returncode == 2 and "'no-such-bucket-here' does not exist" in r.stderr
    proxy = FaultProxy(s3_env.port)
    try:
        proxy.fail_status, proxy.fail_code, proxy.fail_next = 403, "AccessDenied", 10**6
        r = run_cli("list", "--bank", url, env={"AWS_ENDPOINT_URL": proxy.url})
        assert r.returncode == 2 and "access denied" in r.stderr and "s3:ListBucket" in r.stderr
    finally:
        proxy.close()
    r = run_cli("list", "--bank", "s3://")
    assert r.returncode == 2 and "names no bucket" in r.stderr


def test_a_server_without_conditional_writes_is_refused_before_anything_is_written(s3_env, monkeypatch) -> None:
    proxy = FaultProxy(s3_env.port)
    try:
        proxy.strip_conditions = True
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.url)
        url = f"s3://{s3_env.new_bucket()}/b"
        with pytest.raises(GoalbankError, match="ignores conditional writes"):
            put_goal(GoalBank(url))
        keys = s3_env.client().list_objects_v2(Bucket=url.split("/")[2]).get("KeyCount", 0)
        assert keys == 0  # the probe was removed and no bank object was written
    finally:
        proxy.close()


def test_bundles_move_between_a_local_and_an_s3_bank_both_ways(url: str, tmp_path: Path) -> None:
    local = GoalBank(tmp_path / "local")
    put_goal(local, seed=1)
    put_goal(local, seed=2)
    assert run_cli("export", "obsidian", "-o", str(tmp_path / "a.bundle"), bank=local.root).returncode == 0
    r = run_cli("import", str(tmp_path / "a.bundle"), "--bank", url)
    assert r.returncode == 0, r.stderr
    remote = GoalBank(url)
    put_goal(remote, seed=3)
    assert run_cli("export", "obsidian", "-o", str(tmp_path / "b.bundle"), "--bank", url).returncode == 0
    r = run_cli("import", str(tmp_path / "b.bundle"), "--bank", str(tmp_path / "back"))
    assert r.returncode == 0, r.stderr
    back = GoalBank(tmp_path / "back")
    assert back.versions("obsidian") == [1, 2, 3]
    for v in (1, 2, 3):
        assert torch.equal(back.get(f"obsidian:v{v}").goal, remote.get(f"obsidian:v{v}").goal)


def test_listing_reads_only_headers_with_ranged_gets(s3_env, monkeypatch) -> None:
    proxy = FaultProxy(s3_env.port)
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.url)
        url = f"s3://{s3_env.new_bucket()}/b"
        bank = GoalBank(url)
        for i in range(5):
            put_goal(bank, seed=i, dim=100_000)
        proxy.log.clear()
        assert len(GoalBank(url).infos("obsidian")) == 5
        gets = [(m, p, rng) for m, p, rng in proxy.log if m == "GET" and "/tasks/obsidian/v" in p]
        assert len(gets) == 5 and all(rng and rng.startswith("bytes=0-") for _, _, rng in gets)
        proxy.log.clear()
        GoalBank(url).infos("obsidian")  # second time: the header index, no version object read
        assert not [p for m, p, _ in proxy.log if m == "GET" and "/tasks/obsidian/v" in p]
    finally:
        proxy.close()


def test_deployment_loads_through_a_local_cache_and_works_offline(s3_env, tmp_path: Path, monkeypatch) -> None:
    import goalbank

    proxy = FaultProxy(s3_env.port)
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.url)
        monkeypatch.setenv("GOALBANK_CACHE", str(tmp_path / "cache"))
        monkeypatch.setenv("GOALBANK_S3_MAX_ATTEMPTS", "1")
        url = f"s3://{s3_env.new_bucket()}/b"
        bank = GoalBank(url)
        rec = put_goal(bank, seed=4, dim=50_000)
        bank.tag("obsidian:v1", "prod")
        goal, meta = goalbank.load("obsidian@prod", url)  # cold: downloads and keeps it
        assert torch.equal(goal, rec.goal) and meta["version"] == 1
        proxy.log.clear()
        goal, _ = goalbank.load("obsidian@prod", url)  # warm: resolved online, never downloaded again
        assert torch.equal(goal, rec.goal)
        assert not [p for m, p, rng in proxy.log if m == "GET" and "/tasks/obsidian/v1" in p and not rng]
        proxy.fail_status, proxy.fail_code, proxy.fail_next = 503, "ServiceUnavailable", 10**6  # the bucket is down
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            goal, meta = goalbank.load("obsidian@prod", url)
        assert torch.equal(goal, rec.goal) and meta["version"] == 1
        assert any("unreachable" in str(w.message) and "obsidian:v1" in str(w.message) for w in caught)
        with pytest.raises(StorageUnavailableError, match="no cached copy"):
            goalbank.load("obsidian:v2", url)
        blob = next((tmp_path / "cache" / "blobs").iterdir())
        blob.write_bytes(b"damaged")  # a damaged cache entry is never served
        with pytest.raises(GoalbankError, match="missing or damaged"):
            goalbank.load("obsidian@prod", url)
    finally:
        proxy.close()


def test_unknown_s3_bank_reads_say_so(url: str) -> None:
    with pytest.raises(NotFoundError, match="no goalbank bank"):
        GoalBank(url).require_bank()


def test_a_create_whose_reply_was_lost_is_still_its_own_success(s3_env, monkeypatch) -> None:
    """The server stores a PUT but the reply is lost (a 500): botocore retries, the retry sees
    412, and the bank must not read its own object as another writer's."""
    proxy = FaultProxy(s3_env.port)
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.url)
        bank = GoalBank(f"s3://{s3_env.new_bucket()}/b")
        put_goal(bank, seed=1)
        proxy.lose_replies, proxy.lose_match = 1, "/tasks/obsidian/v"
        rec = put_goal(bank, seed=2)
        assert rec.version == 2 and bank.versions("obsidian") == [1, 2] and proxy.lose_replies == 0
        proxy.lose_replies, proxy.lose_match = 1, "/tasks/obsidian/events/"
        bank.tag("obsidian:v1", "prod", expected=None)  # its event landed: it won, and says so
        bank.tag("obsidian:v2", "prod", expected=1)
        proxy.lose_replies = 1
        event = bank.rollback("obsidian", "prod")
        assert (event.old, event.new) == (2, 1) and bank.aliases("obsidian") == {"prod": 1}
        assert [e.action for e in bank.events("obsidian")] == ["move", "move", "rollback"]  # one rollback
    finally:
        proxy.close()


def test_refused_keys_and_tls_failures_are_clear(s3_env, monkeypatch) -> None:
    proxy = FaultProxy(s3_env.port)
    try:
        url = f"s3://{s3_env.new_bucket()}/b"
        proxy.fail_status, proxy.fail_code, proxy.fail_next = 403, "InvalidAccessKeyId", 10**6
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.url)
        with pytest.raises(StorageUnavailableError, match="credentials were refused"):
            GoalBank(url).has_task("obsidian")
    finally:
        proxy.close()
    monkeypatch.setenv("AWS_ENDPOINT_URL", s3_env.url.replace("http://", "https://"))  # TLS to a plain server
    monkeypatch.setenv("GOALBANK_S3_MAX_ATTEMPTS", "1")
    with pytest.raises(StorageUnavailableError, match="cannot reach the S3 endpoint"):
        GoalBank(url).has_task("obsidian")
