"""TrueSkill-style ratings from pairwise judgements, with openskill.

openskill (maintained, MIT) implements Thurstone-Mosteller with full pairing, the Gaussian
model TrueSkill uses, with a permissive licence and releases this year; the `trueskill`
package's last release is from 2018. A rating is (mu, sigma); `ordinal` = mu - 3 sigma is the
conservative skill the paper's tables report. Equal answers are draws, skips are ignored.

The dynamics term tau is openskill's default (25/300) while labelling: it keeps every rollout a
little uncertain, so the `uncertain` pair rule keeps exploring. Comparing goal versions uses
tau = 0 (`VERSION_TAU`): a stored version is frozen, its skill cannot drift, and with tau > 0
sigma settles near 1.2 however many comparisons are made, so the verdict rule could never mean
"more comparisons, more certainty".

openskill's update is online, so one pass over the answers gives a mu that depends on their
order; the order of a blind comparison's answers is arbitrary. Versions are therefore rated as
the mean over `VERSION_ORDERINGS` shuffles of the answers (from a canonical order and a fixed seed,
so a rating is a function of the set of answers alone). One pass over answers with one
comparison's counts cleared the verdict rule in 64 of 200 orderings (benchmarks/rating_rules.py).
"""

from __future__ import annotations

import random
import statistics
from collections.abc import Iterable
from dataclasses import dataclass, field

from openskill.models import ThurstoneMostellerFull

from goalbank.labelling.store import Label
from goalbank.stats import sign_test

#: openskill's default dynamics term (mu0 / 300): used while labelling rollouts
LABELLING_TAU = 25.0 / 300.0
#: no dynamics for frozen goal versions (see the module docstring)
VERSION_TAU = 0.0
#: shuffles of the answers a version rating averages over, and their seed
VERSION_ORDERINGS = 100
ORDERING_SEED = 0
#: recorded with every stored comparison session, so ratings under different rules are told apart
RATING_RULE = f"openskill Thurstone-Mosteller, tau {VERSION_TAU:g}, mean over {VERSION_ORDERINGS} orderings (seed {ORDERING_SEED})"


@dataclass(frozen=True)
class Rating:
    mu: float
    sigma: float
    games: int

    @property
    def ordinal(self) -> float:
        return self.mu - 3 * self.sigma

    def to_dict(self) -> dict[str, float]:
        return {"mu": self.mu, "sigma": self.sigma, "ordinal": self.ordinal, "games": self.games}


def model(tau: float = LABELLING_TAU) -> ThurstoneMostellerFull:
    return ThurstoneMostellerFull(tau=tau)


def rate(labels: Iterable[Label], key: dict[str, str] | None = None, tau: float = LABELLING_TAU) -> dict[str, Rating]:
    """Ratings per item, or per group of items with `key` (item id -> group, e.g. its goal
    version in a blind comparison), from the labels in the order they were given."""
    m = model(tau)
    state: dict[str, object] = {}
    games: dict[str, int] = {}
    for lab in labels:
        if lab.answer == "skip":
            continue
        a, b = (key[lab.left], key[lab.right]) if key else (lab.left, lab.right)
        if a == b:
            continue
        for name in (a, b):
            state.setdefault(name, m.rating(name=name))
            games[name] = games.get(name, 0) + 1
        ranks = {"left": [0, 1], "right": [1, 0], "equal": [0, 0]}[lab.answer]
        [[ra], [rb]] = m.rate([[state[a]], [state[b]]], ranks=ranks)  # type: ignore[list-item]
        state[a], state[b] = ra, rb
    return {n: Rating(r.mu, r.sigma, games[n]) for n, r in state.items()}  # type: ignore[attr-defined]


@dataclass(frozen=True)
class DecisiveCounts:
    """Who won the comparisons that had a winner, for a sign test beside the ratings."""

    wins: dict[str, int] = field(default_factory=dict)
    draws: int = 0

    def p_value(self) -> float:
        """Exact two-sided sign test on the decisive comparisons of two groups (draws left out)."""
        counts = sorted(self.wins.values())
        if len(counts) != 2:
            return 1.0
        return sign_test(counts[1], counts[0])

    def to_dict(self) -> dict[str, object]:
        return {"wins": dict(sorted(self.wins.items())), "draws": self.draws, "sign_test_p": self.p_value()}


def decisive_counts(labels: Iterable[Label], key: dict[str, str]) -> DecisiveCounts:
    """Wins per group (e.g. goal version) and draws; skips and same-group pairs are ignored."""
    wins: dict[str, int] = {}
    draws = 0
    for lab in labels:
        a, b = key[lab.left], key[lab.right]
        if lab.answer == "skip" or a == b:
            continue
        wins.setdefault(a, 0)
        wins.setdefault(b, 0)
        if lab.answer == "equal":
            draws += 1
        else:
            wins[a if lab.answer == "left" else b] += 1
    return DecisiveCounts(wins, draws)


def rate_versions(labels: Iterable[Label], key: dict[str, str]) -> dict[str, Rating]:
    """Order-free ratings of goal versions: tau = 0, mu and sigma averaged over shuffles of the
    answers (see the module docstring)."""
    answers = sorted((lab for lab in labels if lab.answer != "skip" and key[lab.left] != key[lab.right]),
                     key=lambda lab: (lab.rater, lab.left, lab.right, lab.answer))  # the set of answers, not their arrival order
    rng = random.Random(ORDERING_SEED)
    runs = []
    for _ in range(VERSION_ORDERINGS):
        rng.shuffle(answers)
        runs.append(rate(answers, key, tau=VERSION_TAU))
    return {name: Rating(statistics.fmean(r[name].mu for r in runs), statistics.fmean(r[name].sigma for r in runs),
                        runs[0][name].games) for name in (runs[0] if runs else {})}  # fmt: skip


def draw_probability(a: Rating, b: Rating) -> float:
    """How unsure the current ratings are of the outcome a vs b (higher: less sure)."""
    m = model()
    return float(m.predict_draw([[m.rating(mu=a.mu, sigma=a.sigma)], [m.rating(mu=b.mu, sigma=b.sigma)]]))
