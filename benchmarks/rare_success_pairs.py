"""Rare successes: how to pair a few winners with many losers (issue 12's "rare successes").

One iteration's data as a tune collects it from a poor prompt (`pickup_yellow_key`, "fetch
the golden key", about 4% success): --rollouts training episodes under the prompt's goal. On
that one recorded set, every variant below optimises the goal from the prompt with the
BabyAI defaults (lr 3e-3, projection, beta 0.6, 20% held-out pairs), and each checkpoint is
scored on the same --val validation seeds, paired with the prompt:

  losers per winner k = 1 (one loser each: what pairing did before), 2, 4: every winner meets
  k distinct losers (`goalbank.pairs.select_success` with S = k x winners);
  bc: behaviour cloning on the winners (the baseline PGT must beat), same epochs and lr.

Also recorded: how far the winners' and losers' log-probs moved (DPO's known failure with few
pairs is that winners become less likely too). Writes benchmarks/results/rare_success_pairs.json.

    python benchmarks/rare_success_pairs.py [--rollouts 600] [--val 300] [--epochs 150]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

import torch

from goalbank.config import TuneConfig
from goalbank.envs import env_factory
from goalbank.evaluate import evaluate_goal
from goalbank.optimize import optimize_goal
from goalbank.pairs import select_success
from goalbank.pools import make_pool
from goalbank.registry import get_family
from goalbank.rollout import collect
from goalbank.stats import mean_ci, paired_diff_ci
from goalbank.tasks import load_task

OUT = Path(__file__).parent / "results" / "rare_success_pairs.json"
VARIANTS = {"k=1": ("dpo", 1), "k=2": ("dpo", 2), "k=4": ("dpo", 4), "bc": ("bc", 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rollouts", type=int, default=600)
    ap.add_argument("--val", type=int, default=300)
    ap.add_argument("--epochs", type=int, default=150)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    torch.set_num_threads(1)
    t_start = time.perf_counter()
    spec = load_task("pickup_yellow_key")
    adapter = get_family("babyai").build_adapter(spec, {})
    g0 = adapter.initial_goal(spec.prompt)
    pool = make_pool(env_factory(spec, "train", adapter), 64)
    try:
        trajs, _ = collect(adapter, pool, g0, spec.rollout_seeds.seeds(args.rollouts), max_steps=spec.max_steps,
                           scenario="train", goal_ref="prompt", salt="train-0-1")
    finally:
        pool.close()
    wins = sum(t.success for t in trajs)
    ref = evaluate_goal(adapter, spec, g0, "val", args.val, envs=64).values
    print(f"{len(trajs)} rollouts, {wins} winners; prompt {ref.mean():.3f} on {args.val} validation seeds")
    rows: dict[str, Any] = {}
    for name, (loss, k) in VARIANTS.items():
        pairs = select_success([t.success for t in trajs], k * wins, seed=0)
        cfg = TuneConfig.resolve(adapter, spec.tuning, {"loss": loss, "epochs": args.epochs, "checkpoints": 3,
                                                        "max_epochs": 0})
        t0 = time.perf_counter()
        res = optimize_goal(adapter, trajs, pairs, g0, cfg)
        points = []
        for epoch, goal in sorted(res.checkpoints.items()):
            if epoch == 0:
                continue
            vals = evaluate_goal(adapter, spec, goal, "val", args.val, envs=64).values
            h = next(r for r in res.history if int(r["epoch"]) == epoch)
            points.append({"epoch": epoch, "val": mean_ci(vals).to_dict(), "gain": paired_diff_ci(vals, ref).to_dict(),
                           "chosen_delta": h["logps/chosen_delta"], "rejected_delta": h["logps/rejected_delta"],
                           "cos_ref": h["goal/cos_ref"]})
            print(f"{name:4s} epoch {epoch:3d}: {vals.mean():.3f} (gain {points[-1]['gain']['mean']:+.3f} "
                  f"[{points[-1]['gain']['lo']:+.3f}, {points[-1]['gain']['hi']:+.3f}]) winners "
                  f"{h['logps/chosen_delta']:+.2f} nats, losers {h['logps/rejected_delta']:+.2f}", flush=True)
        rows[name] = {"loss": loss, "losers_per_winner": k, "pairs": len(pairs), "seconds": round(time.perf_counter() - t0, 1),
                      "checkpoints": points}
    result = {
        "task": spec.name, "prompt": spec.prompt.get("text"), "rollouts": len(trajs), "winners": wins,
        "val_episodes": args.val, "prompt_val": mean_ci(ref).to_dict(), "variants": rows,
        "command": "python benchmarks/rare_success_pairs.py", "wall_seconds": round(time.perf_counter() - t_start, 1),
        "machine": f"{platform.machine()}, 1 torch thread",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
