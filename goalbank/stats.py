"""Confidence intervals and paired tests, in one place and without scipy.

Evaluation noise is easily read as improvement: 500 episodes give a 95% interval of about +-4 points
(pitfall 6). So every success rate or return goalbank reports comes with a 95% CI, and comparisons
between goals are made on paired episodes (same seeds, same action RNG) with paired intervals and tests.
The t distribution is implemented here from the regularized incomplete beta function.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from statistics import NormalDist
from typing import Any, Literal

import numpy as np

from goalbank.errors import GoalbankError

_STD_NORMAL = NormalDist()
_BETACF_EPS = 1e-15
_TINY = 1e-300
# Beyond this many degrees of freedom the t and normal distributions differ by < 1e-7.
_NORMAL_DF = 1e7


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its interval [lo, hi], sample size and the method that produced it."""

    mean: float
    lo: float
    hi: float
    n: int
    method: str

    @property
    def half_width(self) -> float:
        """Half the interval width: the "+-" to quote next to the mean."""
        return (self.hi - self.lo) / 2

    def to_dict(self) -> dict[str, Any]:
        """Plain fields; an unbounded interval keeps its +-inf (Python's json writes Infinity)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Estimate:
        """Inverse of `to_dict`."""
        try:
            return cls(float(d["mean"]), float(d["lo"]), float(d["hi"]), int(d["n"]), str(d["method"]))
        except KeyError as e:
            raise GoalbankError(
                f"estimate record is missing {e.args[0]!r}",
                hint="write estimates with Estimate.to_dict() and read them back unchanged",
            ) from None

    def __str__(self) -> str:
        return f"{self.mean:.3f} [{self.lo:.3f}, {self.hi:.3f}] (n={self.n})"


# ---------------------------------------------------------------- special functions


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction for the incomplete beta function (modified Lentz, Numerical Recipes betacf)."""
    max_iter = 300 + int(20 * math.sqrt(max(a, b)))
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = 1.0
    d = 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > _TINY else _TINY)
    h = d
    for m in range(1, max_iter + 1):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = 1.0 + aa / c
        c = c if abs(c) > _TINY else _TINY
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = 1.0 + aa / c
        c = c if abs(c) > _TINY else _TINY
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _BETACF_EPS:
            return h
    raise GoalbankError(  # pragma: no cover - not reached for the a, b this module uses
        f"incomplete beta continued fraction did not converge for a={a}, b={b}, x={x}",
        hint="report this input; as a workaround use a normal approximation for very large samples",
    )


def regularized_incomplete_beta(a: float, b: float, x: float) -> float:
    """I_x(a, b) for a, b > 0 and 0 <= x <= 1 (the CDF of Beta(a, b) at x)."""
    if not (a > 0 and b > 0) or not (0.0 <= x <= 1.0):
        raise GoalbankError(
            f"incomplete beta needs a, b > 0 and 0 <= x <= 1, got a={a}, b={b}, x={x}",
            hint="this is an internal helper of the t distribution; check the degrees of freedom",
        )
    return _ibeta(a, b, x, 1.0 - x)


def _ibeta(a: float, b: float, x: float, y: float) -> float:
    """I_x(a, b) with y = 1 - x passed in, so callers that know 1 - x exactly keep its precision."""
    if x <= 0.0:
        return 0.0
    if y <= 0.0:
        return 1.0
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log(y)
    front = math.exp(log_front)
    # The continued fraction converges fast only on this side; use the symmetry I_x(a,b) = 1 - I_{1-x}(b,a).
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, y) / b


def _check_df(df: float) -> float:
    if isinstance(df, bool) or not isinstance(df, int | float | np.integer | np.floating):
        raise GoalbankError(
            f"degrees of freedom must be a number, got {df!r}", hint="use n - 1 for n samples"
        )
    if not (math.isfinite(df) and df > 0):
        raise GoalbankError(f"degrees of freedom must be positive, got {df}", hint="use n - 1 for n samples")
    return float(df)


def student_t_sf(t: float, df: float) -> float:
    """P(T > t) for Student's t with `df` degrees of freedom; accurate far into the upper tail."""
    df = _check_df(df)
    if math.isnan(t):
        raise GoalbankError("t statistic is NaN", hint="check the inputs for NaN values")
    if t < 0:
        return 1.0 - student_t_sf(-t, df)
    if df > _NORMAL_DF:
        return _STD_NORMAL.cdf(-t)
    if math.isinf(t):
        return 0.0
    t2 = t * t
    # x = df / (df + t^2) and 1 - x = t^2 / (df + t^2), each computed directly (no cancellation).
    return 0.5 * _ibeta(df / 2.0, 0.5, df / (df + t2), t2 / (df + t2))


def student_t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with `df` degrees of freedom."""
    return 1.0 - student_t_sf(t, df) if t >= 0 else student_t_sf(-t, df)


def _student_t_pdf(t: float, df: float) -> float:
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    return math.exp(log_c - (df + 1) / 2 * math.log1p(t * t / df))


def _cornish_fisher(z: float, df: float) -> float:
    """Abramowitz & Stegun 26.7.5: t quantile from the normal quantile z, as a series in 1/df."""
    z2 = z * z
    g1 = (z2 + 1) * z / 4
    g2 = ((5 * z2 + 16) * z2 + 3) * z / 96
    g3 = (((3 * z2 + 19) * z2 + 17) * z2 - 15) * z / 384
    g4 = ((((79 * z2 + 776) * z2 + 1482) * z2 - 1920) * z2 - 945) * z / 92160
    return z + g1 / df + g2 / df**2 + g3 / df**3 + g4 / df**4


def student_t_quantile(p: float, df: float) -> float:
    """The t with P(T <= t) = p: closed forms for df = 1, 2; otherwise a Cornish-Fisher start refined
    by bracketed Newton steps on the tail probability (so extreme p stays accurate, ~1e-12)."""
    df = _check_df(df)
    if not (isinstance(p, int | float | np.floating) and 0.0 < p < 1.0):
        raise GoalbankError(f"quantile probability must be in (0, 1), got {p!r}", hint="use e.g. 0.975")
    if p == 0.5:
        return 0.0
    if df == 1.0:  # Cauchy; written with the tail probability so extreme p keep their precision
        return -1.0 / math.tan(math.pi * p) if p < 0.5 else 1.0 / math.tan(math.pi * (1.0 - p))
    if df == 2.0:
        return (2 * p - 1) / math.sqrt(2 * p * (1 - p))
    sign = 1.0 if p > 0.5 else -1.0
    tail = 1.0 - p if p > 0.5 else p  # solve P(T > t) = tail for t > 0
    z = -_STD_NORMAL.inv_cdf(tail)
    if df > _NORMAL_DF:
        return sign * z
    start = _cornish_fisher(z, df)
    lo, hi = 0.0, max(1.0, start if math.isfinite(start) else z)
    while student_t_sf(hi, df) > tail:
        lo, hi = hi, hi * 2.0
    t = start if lo < start < hi else (lo + hi) / 2
    for _ in range(200):
        f = student_t_sf(t, df) - tail
        if f > 0:
            lo = t
        else:
            hi = t
        step = f / _student_t_pdf(t, df)
        new = t + step
        if not lo < new < hi:
            new = (lo + hi) / 2
        if abs(new - t) <= 1e-13 * max(1.0, abs(t)):
            t = new
            break
        t = new
    return sign * t


# ---------------------------------------------------------------- helpers


def _as_1d(values: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1:
        raise GoalbankError(
            f"{what} must be a flat sequence of numbers, got shape {arr.shape}",
            hint="pass one value per episode",
        )
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise GoalbankError(
            f"{what}[{int(bad[0])}] is {arr[bad[0]]}",
            hint="every per-episode value must be a finite number; drop or fix failed episodes",
        )
    return arr


def _check_confidence(confidence: float) -> float:
    if not (isinstance(confidence, int | float) and 0.0 < confidence < 1.0):
        raise GoalbankError(f"confidence must be in (0, 1), got {confidence!r}", hint="use 0.95 for a 95% CI")
    return float(confidence)


def _is_binary(arr: np.ndarray) -> bool:
    return arr.size > 0 and bool(np.all((arr == 0.0) | (arr == 1.0)))


def _t_interval(arr: np.ndarray, confidence: float, method: str) -> Estimate:
    n = arr.size
    m = float(arr.mean())
    if n == 1:
        # One sample says nothing about spread: an honest interval is unbounded.
        return Estimate(m, -math.inf, math.inf, 1, method)
    se = float(arr.std(ddof=1)) / math.sqrt(n)
    half = student_t_quantile(0.5 + confidence / 2, n - 1) * se
    return Estimate(m, m - half, m + half, n, method)


def _wilson_interval(k: int, n: int, confidence: float) -> Estimate:
    z = _STD_NORMAL.inv_cdf(0.5 + confidence / 2)
    p = k / n
    denom = 1 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # the interval holds p exactly; at 0/n and n/n rounding can put a bound an ulp past it
    # (1.0 against 0.9999999999999999), which a figure's error bar then refuses as negative
    return Estimate(p, min(p, max(0.0, center - half)), max(p, min(1.0, center + half)), n, "wilson")


# ---------------------------------------------------------------- intervals


def mean_ci(
    values: Sequence[float] | np.ndarray,
    confidence: float = 0.95,
    method: Literal["auto", "wilson", "t"] = "auto",
) -> Estimate:
    """CI for a mean: Wilson score interval when every value is 0 or 1 (success rates), Student-t otherwise.

    Wilson stays inside [0, 1] and behaves at 0% and 100%, where the normal interval collapses.
    With n = 1 the t interval is (-inf, inf); the Wilson interval is still finite. `method` forces one.
    """
    confidence = _check_confidence(confidence)
    arr = _as_1d(values, "values")
    n = arr.size
    if n == 0:
        raise GoalbankError("cannot estimate a mean from 0 values", hint="evaluate on at least one episode")
    binary = _is_binary(arr)
    if method == "wilson" or (method == "auto" and binary):
        if not binary:
            raise GoalbankError(
                "the Wilson interval needs 0/1 values",
                hint="use method 't' (or 'auto') for returns and other non-binary metrics",
            )
        return _wilson_interval(int(arr.sum()), n, confidence)
    if method not in ("auto", "t"):
        raise GoalbankError(f"unknown CI method {method!r}", hint="use 'auto', 'wilson' or 't'")
    return _t_interval(arr, confidence, "t")


def _paired(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    x, y = _as_1d(a, "a"), _as_1d(b, "b")
    if x.size != y.size:
        raise GoalbankError(
            f"paired samples must have the same length, got {x.size} and {y.size}",
            hint="evaluate both goals on the same list of seeds, one value per seed, in the same order",
        )
    if x.size == 0:
        raise GoalbankError("cannot compare 0 paired episodes", hint="evaluate both goals on some seeds")
    return x, y


def paired_diff_ci(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, confidence: float = 0.95
) -> Estimate:
    """CI for mean(a - b) over paired episodes (same seeds): Student-t on the per-seed differences.

    Pairing removes the seed-to-seed variance both goals share, so the interval is much tighter than
    comparing two independent CIs. Identical differences give [d, d]; a single pair gives (-inf, inf).
    """
    confidence = _check_confidence(confidence)
    x, y = _paired(a, b)
    return _t_interval(x - y, confidence, "paired_t")


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    stat: Callable[[np.ndarray], float] = np.mean,
    n_boot: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
) -> Estimate:
    """Percentile-bootstrap CI of `stat` (e.g. a forgetting metric with no closed form), deterministic
    given `seed`. `mean` is `stat` on the full sample, not the bootstrap average."""
    confidence = _check_confidence(confidence)
    arr = _as_1d(values, "values")
    if arr.size == 0:
        raise GoalbankError("cannot bootstrap 0 values", hint="evaluate on at least one episode")
    if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 1:
        raise GoalbankError(f"n_boot must be a positive integer, got {n_boot!r}", hint="2000 is usual")
    rng = np.random.default_rng(seed)
    n = arr.size
    boots = np.empty(n_boot)
    for i in range(n_boot):
        boots[i] = float(stat(arr[rng.integers(0, n, size=n)]))
    if not np.all(np.isfinite(boots)):
        raise GoalbankError(
            "the bootstrap statistic returned NaN or inf", hint="use a statistic defined on resamples"
        )
    alpha = 1.0 - confidence
    lo, hi = np.quantile(boots, [alpha / 2, 1 - alpha / 2])
    return Estimate(float(stat(arr)), float(lo), float(hi), n, "bootstrap")


# ---------------------------------------------------------------- tests


def sign_test(wins: int, losses: int) -> float:
    """Exact two-sided sign test: p of a split at least this uneven if each is a fair coin."""
    return _mcnemar_exact(wins, losses)


def _mcnemar_exact(n10: int, n01: int) -> float:
    nd = n10 + n01
    if nd == 0:
        return 1.0
    # Exact binomial(nd, 1/2) tail in integers, C(nd, i) built incrementally (O(k) big-int steps, so
    # thousands of discordant seeds stay fast); int / int true division is correctly rounded.
    k = min(n10, n01)
    term = tail = 1
    for i in range(k):
        term = term * (nd - i) // (i + 1)
        tail += term
    return min(1.0, (2 * tail) / (2**nd))


def paired_test(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    method: Literal["auto", "mcnemar", "t"] = "auto",
) -> float:
    """Two-sided p-value for mean(a - b) == 0 on paired episodes.

    Binary a and b: exact McNemar test (binomial on the discordant seeds; 1.0 when there are none).
    Otherwise a paired t-test; with zero variance in the differences p is 1.0 if they are all 0, else 0.0.
    """
    x, y = _paired(a, b)
    binary = _is_binary(x) and _is_binary(y)
    if method == "mcnemar" or (method == "auto" and binary):
        if not binary:
            raise GoalbankError(
                "McNemar's test needs 0/1 outcomes for both goals",
                hint="use method 't' for non-binary metrics",
            )
        n10 = int(np.sum((x == 1.0) & (y == 0.0)))
        n01 = int(np.sum((x == 0.0) & (y == 1.0)))
        return _mcnemar_exact(n10, n01)
    if method not in ("auto", "t"):
        raise GoalbankError(f"unknown test method {method!r}", hint="use 'auto', 'mcnemar' or 't'")
    d = x - y
    n = d.size
    if n < 2:
        raise GoalbankError(
            "a paired t-test needs at least 2 paired episodes", hint="evaluate both goals on more seeds"
        )
    m = float(d.mean())
    sd = float(d.std(ddof=1))
    if sd == 0.0:
        return 1.0 if m == 0.0 else 0.0
    t = m / (sd / math.sqrt(n))
    return min(1.0, 2.0 * student_t_sf(abs(t), n - 1))


def relative_improvement(before: float, after: float) -> float | None:
    """(after - before) / |before|; None when before is 0, where the paper prints "-"."""
    if before == 0:
        return None
    return (after - before) / abs(before)
