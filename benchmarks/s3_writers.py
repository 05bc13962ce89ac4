"""Many writer processes racing on one S3 task: the full-size run behind the suite's 4 x 6 twin
(tests/test_bank_s3.py::test_racing_writer_processes_give_distinct_versions_with_no_gap).

    python benchmarks/s3_writers.py [--writers 8] [--puts 25] [--tag-every 5]

Starts moto's standalone server on this machine, releases every writer at once (a start
barrier, after their imports), and checks what the test checks: each put lands once, versions
1..N with no gap, every alias move logged, `verify` ok. Prints the wall time and puts per
second; writes benchmarks/results/s3_writers.txt.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.s3_support and tests.bank_writer

from goalbank.bank.store import GoalBank
from tests.bank_writer import release_together, spawn_writer
from tests.s3_support import MotoServer

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--writers", type=int, default=8)
    ap.add_argument("--puts", type=int, default=25)
    ap.add_argument("--tag-every", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "s3_writers.txt")
    args = ap.parse_args()
    server = MotoServer().start()
    try:
        os.environ.update(server.env())
        url = f"s3://{server.new_bucket()}/team/bank"
        procs = [spawn_writer(url, "obsidian", args.puts, 64, args.tag_every, f"w{k}", wait_for_go=True)
                 for k in range(args.writers)]
        release_together(procs)
        t0 = time.perf_counter()
        outs = [p.communicate(timeout=1800) for p in procs]
        wall = time.perf_counter() - t0
        failed = [err[-800:] for p, (_, err) in zip(procs, outs, strict=True) if p.returncode != 0]
        bank = GoalBank(url)
        n = args.writers * args.puts
        moves = args.writers * len(range(0, args.puts, args.tag_every))
        reported = sorted(int(x) for out, _ in outs for x in out.split() if x.isdigit())
        checks = {
            "every writer exited 0": not failed,
            f"versions 1..{n}, each reported once": reported == list(range(1, n + 1)) == bank.versions("obsidian"),
            f"{moves} alias moves logged in order": [e.seq for e in bank.events("obsidian")] == list(range(1, moves + 1)),
            "verify ok": bank.verify().ok,
        }
    finally:
        server.stop()
    lines = [f"# python benchmarks/s3_writers.py --writers {args.writers} --puts {args.puts} --tag-every "
             f"{args.tag_every}   ({time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores, moto on localhost)",
             f"{args.writers} writer processes x {args.puts} puts: {wall:.1f} s, {n / wall:.1f} puts/s",
             *(f"  {'ok  ' if ok else 'FAIL'} {what}" for what, ok in checks.items()), *failed]
    print("\n".join(lines))
    args.out.write_text("\n".join(lines) + "\n")
    sys.exit(0 if all(checks.values()) else 1)


if __name__ == "__main__":
    main()
