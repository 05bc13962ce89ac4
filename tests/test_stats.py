from __future__ import annotations

import math

import numpy as np
import pytest

from goalbank.errors import GoalbankError
from goalbank.stats import (
    Estimate,
    bootstrap_ci,
    mean_ci,
    paired_diff_ci,
    paired_test,
    regularized_incomplete_beta,
    relative_improvement,
    student_t_cdf,
    student_t_quantile,
    student_t_sf,
)

Z975 = 1.959964


# ---------------------------------------------------------------- t distribution


@pytest.mark.parametrize(
    ("df", "expected"),
    [(1, 12.706), (2, 4.303), (3, 3.182), (5, 2.571), (10, 2.228), (30, 2.042), (1000, 1.962)],
)
def test_t_quantile_matches_table(df: int, expected: float) -> None:
    assert student_t_quantile(0.975, df) == pytest.approx(expected, abs=6e-4)
    assert student_t_quantile(0.025, df) == pytest.approx(-expected, abs=6e-4)


def test_t_quantile_more_digits_and_tails() -> None:
    # published values to 6 significant digits
    assert student_t_quantile(0.975, 10) == pytest.approx(2.228139, abs=1e-6)
    assert student_t_quantile(0.995, 5) == pytest.approx(4.032143, abs=1e-6)
    assert student_t_quantile(0.95, 3) == pytest.approx(2.353363, abs=1e-6)
    assert student_t_quantile(0.5, 7) == 0.0
    # Cauchy: P(T > 1) = 1/4 exactly
    assert student_t_quantile(0.75, 1) == pytest.approx(1.0, abs=1e-12)
    # a far tail stays consistent with the survival function
    t = student_t_quantile(1 - 1e-9, 4)
    assert student_t_sf(t, 4) == pytest.approx(1e-9, rel=1e-8)


def test_t_quantile_inverts_cdf_for_non_integer_df() -> None:
    for p in (0.01, 0.2, 0.9, 0.999):
        assert student_t_cdf(student_t_quantile(p, 3.5), 3.5) == pytest.approx(p, abs=1e-12)


@pytest.mark.parametrize(("p", "df"), [(0.0, 5), (1.0, 5), (0.5, 0), (0.5, -1), (0.5, math.inf)])
def test_t_quantile_rejects_bad_arguments(p: float, df: float) -> None:
    with pytest.raises(GoalbankError):
        student_t_quantile(p, df)


def test_t_cdf_known_values() -> None:
    # two-sided p-value for t = 2.228 with 10 df is about 0.05 (the table's 97.5% point)
    assert 2 * student_t_sf(2.228, 10) == pytest.approx(0.05, abs=2e-4)
    # Cauchy CDF: 1/2 + atan(t)/pi
    assert student_t_cdf(1.0, 1) == pytest.approx(0.75, abs=1e-13)
    assert student_t_cdf(-3.0, 1) == pytest.approx(0.5 + math.atan(-3.0) / math.pi, abs=1e-13)
    # df = 2 has the closed form 1/2 + t / (2 sqrt(2 + t^2))
    for t in (-4.0, 0.5, 3.0):
        assert student_t_cdf(t, 2) == pytest.approx(0.5 + t / (2 * math.sqrt(2 + t * t)), abs=1e-13)
    assert student_t_cdf(0.0, 9) == pytest.approx(0.5, abs=1e-15)
    assert student_t_sf(math.inf, 9) == 0.0


def test_incomplete_beta_closed_forms() -> None:
    # I_x(1, 1) = x;  I_x(a, 1) = x^a;  I_x(1/2, 1/2) = (2/pi) asin(sqrt x)
    assert regularized_incomplete_beta(1, 1, 0.3) == pytest.approx(0.3, abs=1e-14)
    assert regularized_incomplete_beta(3, 1, 0.6) == pytest.approx(0.6**3, abs=1e-14)
    assert regularized_incomplete_beta(0.5, 0.5, 0.2) == pytest.approx(
        2 / math.pi * math.asin(math.sqrt(0.2))
    )
    assert regularized_incomplete_beta(2, 3, 0.0) == 0.0
    assert regularized_incomplete_beta(2, 3, 1.0) == 1.0
    with pytest.raises(GoalbankError):
        regularized_incomplete_beta(0, 1, 0.5)


# ---------------------------------------------------------------- mean_ci


def test_wilson_interval_matches_formula() -> None:
    values = [1] * 45 + [0] * 55
    est = mean_ci(values)
    n, p, z = 100, 0.45, Z975
    center = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert est.method == "wilson"
    assert est.mean == 0.45 and est.n == 100
    assert est.lo == pytest.approx(center - half, abs=1e-6)
    assert est.hi == pytest.approx(center + half, abs=1e-6)
    assert (est.lo, est.hi) == pytest.approx((0.3561, 0.5475), abs=1e-4)


def test_wilson_interval_at_zero_successes_is_not_degenerate() -> None:
    est = mean_ci([False] * 20)
    z = Z975
    assert est.lo == 0.0
    assert est.hi == pytest.approx(z * z / (20 + z * z), abs=1e-6)


def test_a_wilson_interval_always_holds_its_own_rate() -> None:
    """At 0/n and n/n the bounds used to land an ulp past the rate (40/40: hi 0.9999999999999999),
    and `goalbank tune`'s figure then crashed on a negative error bar."""
    for n in range(1, 301):
        for k in range(n + 1):
            e = mean_ci([1.0] * k + [0.0] * (n - k))
            assert e.lo <= e.mean <= e.hi, (k, n, e.lo, e.mean, e.hi)


def test_t_interval_matches_hand_computation() -> None:
    values = [2.0, 4.0, 4.0, 5.0, 7.0, 8.0]  # mean 5, squared deviations sum to 24
    est = mean_ci(values)
    half = 2.570582 * math.sqrt(24 / 5) / math.sqrt(6)
    assert est.method == "t"
    assert est.mean == pytest.approx(5.0)
    assert (est.lo, est.hi) == pytest.approx((5 - half, 5 + half), abs=1e-5)
    assert est.half_width == pytest.approx(half, abs=1e-5)
    assert mean_ci(values, confidence=0.99).half_width > est.half_width


def test_binary_values_can_be_forced_to_t() -> None:
    assert mean_ci([0, 1, 1, 0], method="t").method == "t"
    with pytest.raises(GoalbankError, match="0/1"):
        mean_ci([0.5, 1.0], method="wilson")


def test_mean_ci_edge_cases() -> None:
    with pytest.raises(GoalbankError, match="0 values"):
        mean_ci([])
    one = mean_ci([3.5])
    assert (one.mean, one.lo, one.hi, one.method) == (3.5, -math.inf, math.inf, "t")
    flat = mean_ci([2.0, 2.0, 2.0])
    assert (flat.lo, flat.hi) == (2.0, 2.0)
    with pytest.raises(GoalbankError, match="finite"):
        mean_ci([1.0, math.nan])
    with pytest.raises(GoalbankError, match="confidence"):
        mean_ci([1.0, 2.0], confidence=95)


# ---------------------------------------------------------------- Estimate


def test_estimate_str_round_trip_and_half_width() -> None:
    est = Estimate(mean=0.447, lo=0.416, hi=0.478, n=1000, method="wilson")
    assert str(est) == "0.447 [0.416, 0.478] (n=1000)"
    assert est.half_width == pytest.approx(0.031)
    assert Estimate.from_dict(est.to_dict()) == est
    with pytest.raises(GoalbankError, match="'lo'"):
        Estimate.from_dict({"mean": 1.0, "hi": 2.0, "n": 3, "method": "t"})


# ---------------------------------------------------------------- paired


def test_paired_diff_ci_matches_hand_computation() -> None:
    a = [5.0, 7.0, 6.0, 9.0]
    b = [4.0, 4.0, 5.0, 5.0]  # differences 1, 3, 1, 4: mean 2.25, sd sqrt(6.75/3)
    est = paired_diff_ci(a, b)
    half = 3.182446 * math.sqrt(6.75 / 3) / 2
    assert est.method == "paired_t" and est.n == 4
    assert est.mean == pytest.approx(2.25)
    assert (est.lo, est.hi) == pytest.approx((2.25 - half, 2.25 + half), abs=1e-5)


def test_paired_identical_is_zero_and_constant_shift_is_degenerate() -> None:
    a = [0.3, 0.9, 0.1, 0.5]
    zero = paired_diff_ci(a, a)
    assert (zero.mean, zero.lo, zero.hi) == (0.0, 0.0, 0.0)
    shifted = paired_diff_ci([x + 0.25 for x in a], a)
    assert shifted.mean == pytest.approx(0.25)
    assert shifted.lo == pytest.approx(0.25) and shifted.hi == pytest.approx(0.25)
    assert paired_test(a, a) == 1.0


def test_pairing_is_tighter_than_independent_intervals() -> None:
    rng = np.random.default_rng(0)
    seed_effect = rng.normal(0, 1, size=200)
    a = seed_effect + 0.1 + rng.normal(0, 0.05, size=200)
    b = seed_effect
    assert paired_diff_ci(a, b).lo > 0
    assert mean_ci(a).lo < mean_ci(b).hi  # unpaired intervals overlap and would hide the gain


def test_paired_length_mismatch() -> None:
    with pytest.raises(GoalbankError, match="same length") as info:
        paired_diff_ci([1.0, 2.0], [1.0])
    assert info.value.hint is not None and "seeds" in info.value.hint
    with pytest.raises(GoalbankError, match="same length"):
        paired_test([1, 0], [1])


def test_mcnemar_exact_p_values() -> None:
    # 10 discordant seeds, all favouring a: p = 2 * 0.5**10
    a = [1] * 10 + [1] * 5 + [0] * 5
    b = [0] * 10 + [1] * 5 + [0] * 5
    assert paired_test(a, b) == pytest.approx(2 * 0.5**10, rel=1e-12)
    # 8 vs 2 discordant: p = 2 * (C(10,0) + C(10,1) + C(10,2)) / 2**10 = 2 * 56 / 1024
    a2 = [1] * 8 + [0] * 2
    b2 = [0] * 8 + [1] * 2
    assert paired_test(a2, b2) == pytest.approx(112 / 1024, rel=1e-12)
    # 30 vs 12 discordant, against math.comb directly
    expected = 2 * sum(math.comb(42, i) for i in range(13)) / 2**42
    assert paired_test([1] * 30 + [0] * 12, [0] * 30 + [1] * 12) == pytest.approx(expected, rel=1e-12)
    # balanced discordance caps at 1, no discordance is 1
    assert paired_test([1, 0], [0, 1]) == 1.0
    assert paired_test([1, 1, 0], [1, 1, 0]) == 1.0
    # thousands of discordant pairs stay exact and finite
    big = paired_test([1] * 3000 + [0] * 2900, [0] * 3000 + [1] * 2900)
    assert 0.0 < big < 1.0


def test_sign_test_is_the_exact_binomial_on_decisive_comparisons() -> None:
    from goalbank.stats import sign_test

    assert sign_test(8, 2) == pytest.approx(112 / 1024, rel=1e-12) == sign_test(2, 8)
    assert sign_test(0, 0) == 1.0 and sign_test(5, 5) == 1.0


def test_paired_t_test_p_value() -> None:
    # differences 1, 3, 1, 4: t = 2.25 / (sqrt(2.25) / 2) = 3.0 with 3 df
    p = paired_test([5.0, 7.0, 6.0, 9.0], [4.0, 4.0, 5.0, 5.0])
    # two-sided P(|T_3| > 3): with theta = atan(t/sqrt(3)), p = 1 - (2/pi)(theta + sin(theta)cos(theta))
    theta = math.atan(3.0 / math.sqrt(3))
    expected = 1 - 2 / math.pi * (theta + math.sin(theta) * math.cos(theta))
    assert p == pytest.approx(expected, abs=1e-12)
    assert p == pytest.approx(0.0577, abs=1e-4)


def test_paired_t_test_zero_variance_and_too_few() -> None:
    assert paired_test([1.5, 2.5], [1.0, 2.0]) == 0.0
    with pytest.raises(GoalbankError, match="at least 2"):
        paired_test([1.5], [1.0])


def test_paired_test_method_override() -> None:
    a = [1] * 10 + [0] * 10
    b = [0] * 20
    assert paired_test(a, b, method="t") != paired_test(a, b)
    with pytest.raises(GoalbankError, match="0/1"):
        paired_test([0.5, 1.0], [1.0, 0.0], method="mcnemar")


# ---------------------------------------------------------------- bootstrap & relative


def test_bootstrap_is_deterministic_and_covers_the_mean() -> None:
    values = np.random.default_rng(1).normal(2.0, 1.0, size=200)
    e1 = bootstrap_ci(values, seed=3)
    e2 = bootstrap_ci(values, seed=3)
    e3 = bootstrap_ci(values, seed=4)
    assert e1 == e2
    assert (e1.lo, e1.hi) != (e3.lo, e3.hi)
    assert e1.method == "bootstrap" and e1.n == 200
    assert e1.mean == pytest.approx(float(values.mean()))
    assert e1.lo < e1.mean < e1.hi
    # close to the t interval for a mean of normal data
    assert e1.half_width == pytest.approx(mean_ci(values).half_width, rel=0.15)


def test_bootstrap_custom_stat_and_errors() -> None:
    est = bootstrap_ci([1.0, 2.0, 3.0, 100.0], stat=np.median, n_boot=500, seed=0)
    assert est.mean == 2.5
    assert 1.0 <= est.lo <= est.hi <= 100.0
    with pytest.raises(GoalbankError, match="n_boot"):
        bootstrap_ci([1.0, 2.0], n_boot=0)
    with pytest.raises(GoalbankError, match="0 values"):
        bootstrap_ci([])


def test_relative_improvement() -> None:
    assert relative_improvement(0.244, 0.488) == pytest.approx(1.0)
    assert relative_improvement(-2.0, -1.0) == pytest.approx(0.5)
    assert relative_improvement(4.0, 3.0) == pytest.approx(-0.25)
    assert relative_improvement(0.0, 0.3) is None
