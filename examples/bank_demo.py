"""A tour of the goal bank with the real CLI: store, promote, roll back, verify, bundle.

Run with `make demo`. The goals here are random stand-ins; `goalbank tune` produces real ones.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from goalbank import GoalBank, load


def cli(*args: str) -> None:
    print(f"\n$ goalbank {' '.join(args)}", flush=True)
    subprocess.run([sys.executable, "-m", "goalbank.cli.app", *args], check=False)


def main() -> None:
    root = Path(os.environ.get("GOALBANK_HOME") or tempfile.mkdtemp()) / "bank-demo"
    os.environ["GOALBANK_HOME"] = str(root)
    bank = GoalBank(root)
    g = torch.Generator().manual_seed(0)
    start = len(bank.versions("obsidian"))  # re-running the demo adds to the same bank
    for i in range(3):
        bank.put(
            "obsidian",
            torch.randn(512, generator=g),
            prompt="mine obsidian",
            adapter="steve1",
            policy_fingerprint="sha256:demo-policy",
            parent=start + i or None,
            method="pgt-dpo",
            metrics={
                "id": {
                    "mean": 0.42 + 0.05 * i,
                    "lo": 0.38 + 0.05 * i,
                    "hi": 0.46 + 0.05 * i,
                    "n": 500,
                    "seed_set": "demo-id",
                }
            },
        )
    latest = bank.versions("obsidian")[-1]
    bank.tag(f"obsidian:v{latest - 1}", "prod", reason="demo release")
    bank.tag(f"obsidian:v{latest}", "prod", reason="better in distribution")
    cli("list")
    cli("history", "obsidian")
    cli("rollback", "obsidian", "prod", "--reason", "regressed out of distribution")
    cli("diff", f"obsidian:v{latest - 1}", f"obsidian:v{latest}")
    cli("verify")
    goal, meta = load("obsidian@prod")
    print(f"\ndeployment: loaded obsidian@prod = v{meta['version']}, shape {tuple(goal.shape)}")
    bundle = root.parent / "obsidian.goalbank"
    cli("export", "obsidian", "--output", str(bundle))
    print(f"\nbank at {root}")


if __name__ == "__main__":
    main()
