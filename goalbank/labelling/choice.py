"""Which pair to show next, by one of two rules (`PAIR_RULES`).

* `uncertain` (the default for a tuning round): among up to 400 pairs this rater has not judged,
  the one with the highest predicted draw probability under openskill's model (the pair the
  ratings are least sure of). It pins ratings down fastest, but it shows close pairs by design:
  in three scripted rounds of `clear_of_walls` most were two failures that wall clearance
  decided, and the tuned goal traded success for clearance (docs/labelling.md).
* `balanced`: the rollout this rater has judged least often, against an opponent drawn
  uniformly from the least-judged ones it has not met. Every rollout is judged about
  equally often and pairs are an unbiased sample of the ranking, so a tuning round sees
  success-against-failure pairs as often as the rollouts mix them. In the same three rounds
  it kept success and lost clearance (docs/labelling.md).

Both draw from a generator seeded by the rater's name and the label count, so the order is
reproducible. In a blind comparison of two goal versions the pairs are fixed (the same seed
under each version) and only their order and sides are drawn.
"""

from __future__ import annotations

import hashlib
import random
from collections import Counter
from collections.abc import Sequence

from goalbank.labelling.ratings import Rating, draw_probability, rate
from goalbank.labelling.store import Label

PRIOR = Rating(25.0, 25.0 / 3, 0)
CANDIDATES = 400  # pairs scored per choice: enough to find an uncertain one, cheap per request


def rng_for(rater: str, n: int) -> random.Random:
    return random.Random(int.from_bytes(hashlib.sha256(f"{rater}:{n}".encode()).digest()[:8], "little"))


def next_balanced_pair(items: Sequence[str], labels: Sequence[Label], rater: str) -> tuple[str, str] | None:
    """The least-judged rollout against one drawn uniformly from the least-judged it has not met
    (never from the ratings, so the pairs do not lean towards close ones)."""
    mine = [lab for lab in labels if lab.rater == rater]
    seen = {frozenset((lab.left, lab.right)) for lab in mine}
    judged = Counter(i for lab in mine for i in (lab.left, lab.right))
    rng = rng_for(rater, len(labels))
    tie_break = {i: rng.random() for i in items}
    for a in sorted(items, key=lambda i: (judged[i], tie_break[i])):
        opponents = [b for b in items if b != a and frozenset((a, b)) not in seen]
        if opponents:
            fewest = min(judged[b] for b in opponents)
            b = rng.choice([o for o in opponents if judged[o] == fewest])
            return (a, b) if rng.random() < 0.5 else (b, a)
    return None


def next_uncertain_pair(items: Sequence[str], labels: Sequence[Label], rater: str) -> tuple[str, str] | None:
    """The unjudged pair whose outcome the current ratings are least sure of."""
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


#: each rule's chooser, the default first (`goalbank label --pairs`)
PAIR_RULES = {"uncertain": next_uncertain_pair, "balanced": next_balanced_pair}


def next_pair(items: Sequence[str], labels: Sequence[Label], rater: str,
              rule: str = "uncertain") -> tuple[str, str] | None:
    """The next unjudged pair of `items` for `rater` by `rule`, sides drawn at random."""
    return PAIR_RULES[rule](items, labels, rater)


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
