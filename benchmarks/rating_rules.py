"""Why goal versions are rated with tau = 0 and averaged over orderings (docs/labelling.md).

Two checks on goalbank's own rating code (goalbank.labelling.ratings), no people needed:

1. sigma after n games between two versions, under openskill's default tau (25/300, added to
   sigma every game) and under tau = 0. With tau > 0, sigma settles, so more comparisons could
   never make the verdict surer.
2. One pass of the online update over a fixed set of answers, in shuffled orders: the answer
   counts of the 200-seed blind comparison (119 won, 45 lost, 36 equal). The mu gap and the
   verdict rule's outcome move with the order alone; the mean over `VERSION_ORDERINGS` shuffles
   (what goalbank stores) does not depend on the order the answers arrived in.

    python benchmarks/rating_rules.py [--out benchmarks/results/rating_rules.json]
"""

from __future__ import annotations

import argparse
import json
import random
from pathlib import Path

from goalbank.bank.ratings import verdict
from goalbank.labelling.ratings import LABELLING_TAU, VERSION_TAU, rate, rate_versions
from goalbank.labelling.store import Label

KEY = {"a": "a", "b": "b"}


def answers(won: int, lost: int, equal: int, rng: random.Random) -> list[Label]:
    """`won` answers preferring a, `lost` preferring b, `equal` draws, each side drawn at random."""
    out = []
    for i, outcome in enumerate(["won"] * won + ["lost"] * lost + ["equal"] * equal):
        left, right = ("a", "b") if rng.random() < 0.5 else ("b", "a")
        answer = "equal" if outcome == "equal" else "left" if (left == "a") == (outcome == "won") else "right"
        out.append(Label(id=str(i), rater="r", at=float(i), left=left, right=right, answer=answer, mode="compare"))
    return out


def sigma_after(games: int, tau: float, seed: int) -> float:
    """a's sigma after `games` answers between evenly matched versions (each answer a coin flip)."""
    rng = random.Random(seed)
    flips = [rng.random() < 0.5 for _ in range(games)]
    labels = answers(sum(flips), games - sum(flips), 0, rng)
    rng.shuffle(labels)
    return rate(labels, KEY, tau=tau)["a"].sigma


def shuffled_passes(won: int, lost: int, equal: int, orderings: int, seed: int) -> dict:
    rng = random.Random(seed)
    labels = answers(won, lost, equal, rng)
    gaps, cleared = [], 0
    for _ in range(orderings):
        rng.shuffle(labels)
        r = rate(labels, KEY, tau=VERSION_TAU)
        gaps.append(r["a"].mu - r["b"].mu)
        cleared += verdict(r["a"].to_dict(), r["b"].to_dict()) == "better"
    mean = rate_versions(labels, KEY)
    again = rate_versions(list(reversed(labels)), KEY)  # the same answers arriving in another order
    return {"answers": {"won": won, "lost": lost, "equal": equal}, "orderings": orderings,
            "one_pass_mu_gap": {"min": min(gaps), "max": max(gaps)}, "one_pass_cleared_better": cleared,
            "mean_over_orderings": {k: v.to_dict() for k, v in mean.items()},
            "mean_over_orderings_verdict": verdict(mean["a"].to_dict(), mean["b"].to_dict()),
            "order_free": all(mean[k] == again[k] for k in mean)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="Also write the numbers as JSON here.")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    sigmas = {f"{name} (tau {tau:g})": {n: sigma_after(n, tau, args.seed) for n in (200, 400, 1600)}
              for name, tau in (("labelling default", LABELLING_TAU), ("versions", VERSION_TAU))}  # fmt: skip
    for name, by_n in sigmas.items():
        print(f"sigma after n games, {name}: " + ", ".join(f"{n}: {s:.2f}" for n, s in by_n.items()))
    study = shuffled_passes(119, 45, 36, orderings=200, seed=args.seed)
    gap = study["one_pass_mu_gap"]
    print(f"one pass over 119 won / 45 lost / 36 equal, {study['orderings']} orderings: mu gap "
          f"{gap['min']:.2f} to {gap['max']:.2f}; cleared the verdict rule in {study['one_pass_cleared_better']}")
    m = study["mean_over_orderings"]
    print(f"mean over orderings (stored): a {m['a']['mu']:.2f} ± {m['a']['sigma']:.2f}, b {m['b']['mu']:.2f} ± "
          f"{m['b']['sigma']:.2f}: {study['mean_over_orderings_verdict']}; the same for another arrival order: "
          f"{study['order_free']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"sigma": sigmas, "orderings": study, "seed": args.seed,
                                        "command": "python benchmarks/rating_rules.py --out " + str(args.out)}, indent=1))


if __name__ == "__main__":
    main()
