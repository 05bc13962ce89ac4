"""Which pair to show next: the one whose outcome the current ratings are least sure of.

Among the pairs this rater has not judged, the next pair maximises openskill's predicted draw
probability between the two items' current ratings (unrated items start equal, so the first
pairs are drawn uniformly, from a generator seeded by the rater's name and the label count,
which makes the order reproducible). In a blind comparison of two goal versions the pairs are
fixed (the same seed under each version) and only their order and sides are drawn.
"""

from __future__ import annotations

import hashlib
import random
from collections.abc import Sequence

from goalbank.labelling.ratings import Rating, draw_probability, rate
from goalbank.labelling.store import Label

PRIOR = Rating(25.0, 25.0 / 3, 0)
CANDIDATES = 400  # pairs scored per choice: enough to find an uncertain one, cheap per request


def rng_for(rater: str, n: int) -> random.Random:
    return random.Random(int.from_bytes(hashlib.sha256(f"{rater}:{n}".encode()).digest()[:8], "little"))


def next_pair(items: Sequence[str], labels: Sequence[Label], rater: str) -> tuple[str, str] | None:
    """The most informative unjudged pair of `items` for `rater`, sides drawn at random."""
    if len(items) < 2:
        return None
    seen = {frozenset((lab.left, lab.right)) for lab in labels if lab.rater == rater}
    ratings = rate(labels)
    rng = rng_for(rater, len(labels))
    pool = list(items)
    n_pairs = len(pool) * (len(pool) - 1) // 2
    if n_pairs <= CANDIDATES:  # few items: score every unjudged pair, so "finished" means all judged
        candidates = [(a, b) for i, a in enumerate(pool) for b in pool[i + 1:]]
        rng.shuffle(candidates)
    else:
        candidates = [tuple(rng.sample(pool, 2)) for _ in range(CANDIDATES)]
    best: tuple[float, tuple[str, str]] | None = None
    for a, b in candidates:
        if frozenset((a, b)) in seen:
            continue
        score = draw_probability(ratings.get(a, PRIOR), ratings.get(b, PRIOR))
        if best is None or score > best[0]:
            best = (score, (a, b) if rng.random() < 0.5 else (b, a))
    return best[1] if best else None


def next_comparison(pairs: Sequence[tuple[str, str]], labels: Sequence[Label], rater: str) -> tuple[str, str] | None:
    """The next fixed pair (version A's episode, version B's) this rater has not judged, sides
    shuffled so that the page never tells which version is which."""
    seen = {frozenset((lab.left, lab.right)) for lab in labels if lab.rater == rater}
    todo = [p for p in pairs if frozenset(p) not in seen]
    if not todo:
        return None
    rng = rng_for(rater, len(labels))
    a, b = todo[rng.randrange(len(todo))]
    return (a, b) if rng.random() < 0.5 else (b, a)
