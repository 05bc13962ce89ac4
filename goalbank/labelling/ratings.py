"""TrueSkill-style ratings from pairwise judgements, with openskill.

openskill (maintained, MIT) implements Thurstone-Mosteller with full pairing, the Gaussian
model TrueSkill uses, with a permissive licence and releases this year; the `trueskill`
package's last release is from 2018. A rating is (mu, sigma); `ordinal` = mu - 3 sigma is the
conservative skill the paper's tables report. Equal answers are draws, skips are ignored.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from openskill.models import ThurstoneMostellerFull

from goalbank.labelling.store import Label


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


def model() -> ThurstoneMostellerFull:
    return ThurstoneMostellerFull()


def rate(labels: Iterable[Label], key: dict[str, str] | None = None) -> dict[str, Rating]:
    """Ratings per item, or per group of items with `key` (item id -> group, e.g. its goal
    version in a blind comparison), from the labels in the order they were given."""
    m = model()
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


def draw_probability(a: Rating, b: Rating) -> float:
    """How unsure the current ratings are of the outcome a vs b (higher: less sure)."""
    m = model()
    return float(m.predict_draw([[m.rating(mu=a.mu, sigma=a.sigma)], [m.rating(mu=b.mu, sigma=b.sigma)]]))
