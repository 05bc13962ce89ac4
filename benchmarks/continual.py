"""goalbank vs sequential full fine-tuning on a task sequence (the paper's continual-learning
comparison), on the embedded default.

    python benchmarks/continual.py      # the README's numbers (about 10 min on 2 cores)

Both methods see the same task order, rollouts per iteration, pair selection and DPO loss.
goalbank tunes one goal per task on the frozen policy; the baseline trains every policy weight
with the prompt's goal (the paper's "naive continual learning"). After each stage every task is
re-evaluated on the same paired seeds. Writes the two matrices, forgetting and BWT (with 95%
CIs) to benchmarks/results/continual.json and a side-by-side heat-map to continual.png.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from rich.console import Console

from goalbank.bank.store import GoalBank
from goalbank.baselines.full_finetune import run_finetune_sequence
from goalbank.config import TuneConfig
from goalbank.continual import plot_matrices, run_goalbank_sequence
from goalbank.progress import make_progress
from goalbank.registry import get_family
from goalbank.tasks import load_task


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--tasks",
        nargs="+",
        default=["pickup_blue_box", "pickup_red_ball", "goto_grey_key", "pickup_green_key"],
    )
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--finetune-lr", type=float, default=1e-3)
    ap.add_argument("--iterations", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "continual")
    args = ap.parse_args()
    console = Console(stderr=True)
    specs = [load_task(t) for t in args.tasks]
    family = get_family(specs[0].family)
    adapter = family.build_adapter(specs[0])
    cfg = TuneConfig.resolve(adapter, specs[0].tuning, {"iterations": args.iterations, "eval_episodes": 300})
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, make_progress(console) as progress:
        gb = run_goalbank_sequence(
            specs,
            adapter,
            GoalBank(Path(tmp) / "bank"),
            cfg,
            episodes=args.episodes,
            progress=progress,
            log=console.print,
        )
        ft = run_finetune_sequence(
            specs, family.build_adapter(specs[0]), cfg, lr=args.finetune_lr, episodes=args.episodes, progress=progress
        )
    out = {
        "tasks": args.tasks,
        "episodes": args.episodes,
        "finetune_lr": args.finetune_lr,
        "tune": cfg.__dict__,
        "goalbank": gb.to_dict(),
        "full_finetune": ft.to_dict(),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(out, indent=1) + "\n")
    plot_matrices([gb, ft], args.out.with_suffix(".png"))
    for m in (gb, ft):
        print(f"\n{m.method}")
        print("after \\ on  " + "  ".join(f"{t[:16]:>16}" for t in m.tasks))
        for i, row in enumerate(m.scores):
            print(
                f"{m.tasks[i][:12]:>12}  "
                + "  ".join(f"{e.mean:6.3f} ±{(e.hi - e.lo) / 2:.3f}  " for e in row)
            )
        for t, e in m.forgetting().items():
            print(f"  forgetting {t}: {e.mean:+.3f} [{e.lo:+.3f}, {e.hi:+.3f}]")
        b = m.bwt()
        print(f"  BWT {b.mean:+.3f} [{b.lo:+.3f}, {b.hi:+.3f}]   average final {m.average_final():.3f}")
    print(f"\nwrote {args.out.with_suffix('.json')} and {args.out.with_suffix('.png')} ({out['seconds']} s)")


if __name__ == "__main__":
    main()
