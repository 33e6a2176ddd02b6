"Fast checks of ksrl.budget: the schedule's values (k = 1 included), its errors, and the proof's bounds on a grid."
import math
from fractions import Fraction
import numpy as np
import pytest
from ksrl.budget import (thinning_budget, coreset_floor, regret_exponents, coreset_exponents, growth,
                         regret_sum, regret_sum_bound, budget_scale)

ALPHAS = [0, 0.1, 0.25, 0.5, 0.75, 0.9, 1]

def test_values():
    assert thinning_budget(10, 0.5) == pytest.approx(10 ** -1.5, rel=1e-12)
    assert thinning_budget(10, 0.5, eps0=4.0) == pytest.approx(4 * 10 ** -1.5, rel=1e-12)
    assert growth(100, 0.5) == pytest.approx(math.sqrt(100 ** 1.5 * math.log(100)), rel=1e-12)
    assert coreset_floor(100, 0.5) == math.ceil(math.sqrt(100 ** 1.5 * math.log(100))) == 68
    assert coreset_floor(100, 0.5, c=2.0) == math.ceil(2 * math.sqrt(100 ** 1.5 * math.log(100)))
    assert coreset_floor(2, 0) == 2 and coreset_floor(1000, 1) == 2629
    assert isinstance(coreset_floor(5, 0.5), int) and isinstance(thinning_budget(5, 0.5), float)

def test_k_equals_one_convention():
    for a in ALPHAS:
        assert thinning_budget(1, a) == 1.0 and thinning_budget(1, a, eps0=3.0) == 3.0   # limit of k^-(1+alpha)
        assert growth(1, a) == 0.0 and coreset_floor(1, a) == 1 and coreset_floor(1, a, c=50.0) == 1

@pytest.mark.parametrize("alpha", ALPHAS)
def test_budget_is_paper_formula_and_floor_is_ceil(alpha):
    k = np.arange(2, 2001)
    np.testing.assert_allclose(thinning_budget(k, alpha), np.log(k) / growth(k, alpha) ** 2, rtol=1e-12)
    for c in (0.3, 1.0, 2.5):
        fl = coreset_floor(k, alpha, c=c)
        assert fl.dtype == np.int64 and (fl >= c * growth(k, alpha)).all() and (fl - 1 < c * growth(k, alpha)).all()
        assert (fl >= 1).all() and (np.diff(fl) >= 0).all()

def test_errors():
    for bad in (-0.01, 1.01, float("nan"), float("inf"), True, "0.5", None):
        with pytest.raises(ValueError, match="`alpha`"): thinning_budget(2, bad)
        with pytest.raises(ValueError, match="`alpha`"): coreset_floor(2, bad)
        with pytest.raises(ValueError, match="`alpha`"): regret_exponents(bad)
    for bad_k in (0, -3, np.array([1, 0])):
        with pytest.raises(ValueError, match="`k` must be >= 1"): thinning_budget(bad_k, 0.5)
        with pytest.raises(ValueError, match="`k` must be >= 1"): coreset_floor(bad_k, 0.5)
    for bad_k in (1.5, 2.0, True, "3"):
        with pytest.raises(TypeError, match="`k` must be an integer"): thinning_budget(bad_k, 0.5)
    for bad in (0, 0.0, -1, float("nan"), float("inf"), False):
        with pytest.raises(ValueError, match="`eps0`"): thinning_budget(2, 0.5, eps0=bad)
        with pytest.raises(ValueError, match="`c`"): coreset_floor(2, 0.5, c=bad)

def test_regret_exponents_and_table2():
    assert regret_exponents(Fraction(1, 2)) == (Fraction(3, 4), Fraction(5, 4))   # the paper's Table 2 says T^1/4 H^7/4
    assert regret_exponents(0) == (1, 1) and regret_exponents(1) == (Fraction(1, 2), Fraction(3, 2))
    assert regret_exponents(0.5) == (0.75, 1.25)
    assert coreset_exponents(Fraction(1, 2)) == (Fraction(3, 4), Fraction(-3, 4)) and coreset_exponents(1)[0] == 1
    for a in ALPHAS:
        eT, eH = regret_exponents(a)
        assert eT + eH == pytest.approx(2) and 0.5 <= eT <= 1

@pytest.mark.parametrize("alpha", ALPHAS)
def test_integral_bound_holds_and_is_sharp(alpha):
    for K in (1, 2, 3, 7, 100, 5000, 200_000):
        s, b = regret_sum(K, alpha), regret_sum_bound(K, alpha)
        assert s <= b * (1 + 1e-12)
        assert s >= ((K + 1) ** (1 - alpha / 2) - 1) / (1 - alpha / 2) - 1e-9
    assert regret_sum(200_000, alpha) / regret_sum_bound(200_000, alpha) > 0.99   # so the paper's factor 2 is loose

def test_ceil_episodes_need_the_factor_two():
    worst = 0
    for a in ALPHAS:
        for H in (1, 3, 10, 200):
            for T in (H, H + 1, 2 * H - 1, 5 * H + 2, 100 * H + 1):
                x, s = T / H, regret_sum(math.ceil(T / H), a)
                assert s <= 2 * x ** (1 - a / 2) / (1 - a / 2) * (1 + 1e-12)
                worst = max(worst, s / (x ** (1 - a / 2) / (1 - a / 2)))
    assert worst > 1   # the constant-1 bound in T/H fails when H does not divide T

@pytest.mark.parametrize("alpha", ALPHAS)
def test_T2_chain(alpha):
    rng = np.random.default_rng(0)
    for H_over_M in (1, 4, 30):
        for k in (2, 15, 120):
            step = rng.integers(0, H_over_M + 1, size=k); step[0] = max(step[0], 1)
            sizes = np.cumsum(step).astype(float)
            eps = thinning_budget(np.arange(1, k + 1), alpha)
            ratio = sizes / (sizes + H_over_M)
            T2 = sum(eps[i] * np.prod(ratio[i:k - 1]) ** 2 for i in range(k))
            bound = (eps * np.arange(1, k + 1) ** 2).sum() / k ** 2
            assert T2 <= bound * (1 + 1e-12) <= float(k) ** -alpha * (1 + 1e-10)

def test_budget_scale_standard_normal():
    x = np.random.default_rng(0).normal(size=(20_000, 3))
    assert budget_scale(x, -x) == pytest.approx(6.0, rel=0.02)    # E[k0(x,x)] = 2d for IMQ(1, -1/2, 1)
    np.testing.assert_allclose(budget_scale(x[:3], -x[:3]), ((x[:3] ** 2).sum(1) + 3).mean(), rtol=1e-12)

def test_regret_sum_needs_one_integer_K():
    for bad in (np.array([3, 4]), np.array(3), 2.0, np.float64(3.0), True, np.bool_(True), "3", None):
        with pytest.raises(TypeError, match="`K` must be a scalar integer"): regret_sum(bad, 0.5)
        with pytest.raises(TypeError, match="`K` must be a scalar integer"): regret_sum_bound(bad, 0.5)
    for bad in (0, -1, np.int64(0)):
        with pytest.raises(ValueError, match="`K` must be >= 1"): regret_sum(bad, 0.5)
        with pytest.raises(ValueError, match="`K` must be >= 1"): regret_sum_bound(bad, 0.5)

def test_numpy_scalars_are_numbers():
    assert regret_sum(np.int64(10), np.float64(0.5)) == regret_sum(10, 0.5)
    assert regret_sum_bound(np.int32(10), np.float32(0.5)) == pytest.approx(regret_sum_bound(10, 0.5), rel=1e-7)
    assert thinning_budget(np.int64(10), np.float64(0.5), eps0=np.float32(4.0)) == pytest.approx(4 * 10 ** -1.5, rel=1e-7)
    assert coreset_floor(np.int64(100), np.float32(0.5), c=np.int64(1)) == 68
    assert growth(np.int32(100), np.int64(1)) == growth(100, 1)
    assert regret_exponents(np.int64(1)) == (Fraction(1, 2), Fraction(3, 2))
    assert regret_exponents(np.float64(0.5)) == (0.75, 1.25) and coreset_exponents(np.int64(0)) == (Fraction(1, 2), Fraction(-1, 2))
    for bad in (np.bool_(True), np.float64("nan"), np.float64(-1.0)):
        with pytest.raises(ValueError, match="`eps0`"): thinning_budget(2, 0.5, eps0=bad)
        with pytest.raises(ValueError, match="`c`"): coreset_floor(2, 0.5, c=bad)
    with pytest.raises(ValueError, match="`alpha`"): thinning_budget(2, np.bool_(False))
    with pytest.raises(TypeError, match="`k` must be an integer"): coreset_floor(np.float64(3.0), 0.5)

def test_regret_sum_any_K_in_bounded_memory():
    "Large K: first 10^6 terms added one by one, the rest by Euler–Maclaurin; exact to rounding against Hurwitz zeta."
    import time, tracemalloc
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 40
    def ref(K, a):   # Σ_{k<=K} k^-s = ζ(s) - ζ(s, K+1), by analytic continuation for s in (0, 1/2]
        s = mpmath.mpf(a) / 2
        return mpmath.mpf(K) if a == 0 else mpmath.zeta(s) - mpmath.zeta(s, K + 1)
    for a in ALPHAS:
        for K in (10 ** 6, 10 ** 6 + 1, 3 * 10 ** 6 + 5, 10 ** 9, 10 ** 12, 10 ** 18, 10 ** 100):
            v = regret_sum(K, a)
            assert abs(mpmath.mpf(v) / ref(K, a) - 1) < 2e-15, (a, K)
            assert v <= regret_sum_bound(K, a) * (1 + 1e-12)
    exact = math.fsum(float((np.arange(i, min(i + 10 ** 6, 5 * 10 ** 6 + 3), dtype=np.float64) ** -0.25).sum())
                      for i in range(1, 5 * 10 ** 6 + 3, 10 ** 6))   # the exact sum at K = 5e6 + 2, in blocks
    assert regret_sum(5 * 10 ** 6 + 2, 0.5) == pytest.approx(exact, rel=1e-14)
    tracemalloc.start(); t0 = time.perf_counter()
    regret_sum(10 ** 9, 0.5)
    dt, peak = time.perf_counter() - t0, tracemalloc.get_traced_memory()[1]; tracemalloc.stop()
    assert peak < 20e6 and dt < 5, (peak, dt)   # was a 16 GB array and 39 s before failing
    assert regret_sum(10 ** 18, 0) == 1e18
    with pytest.raises(OverflowError, match="`K` .* too large"): regret_sum(10 ** 400, 0.5)
    with pytest.raises(OverflowError, match="`K` .* too large"): regret_sum_bound(10 ** 400, 0.5)

def test_coreset_floor_is_exact_for_large_k():
    "No int64 wrap-round, and no (1 - 1e-12) undercount: the floor is the exact ceiling, checked in 60-digit decimals."
    import decimal
    D = decimal.Decimal
    def is_ceiling(n, k, a, c):
        with decimal.localcontext() as ctx:
            ctx.prec = 60
            v = D(c) ** 2 * D(k) ** (1 + D(a)) * D(k).ln()
            return D(n - 1) ** 2 < v <= D(n) ** 2
    for k in (10 ** 6 + 3, 10 ** 12, 10 ** 13, 10 ** 15, 10 ** 18, 2 ** 63 - 1):
        for a in (0, 0.25, 0.5, 1):
            for c in (1.0, 2.0, 0.3):
                n = coreset_floor(k, a, c=c)
                assert type(n) is int and is_ceiling(n, k, a, c), (k, a, c, n)
    assert coreset_floor(10 ** 18, 1.0, c=2.0) == 12_875_796_157_736_083_438   # was -9223372036854775808
    assert coreset_floor(10 ** 13, 1) - math.ceil(math.sqrt(1e26 * math.log(1e13)) * (1 - 1e-12)) >= 5
    big = np.array([10 ** 12, 10 ** 15, 10 ** 18])
    fl = coreset_floor(big, 1.0)
    assert fl.dtype == np.int64 and fl.tolist() == [coreset_floor(int(k), 1.0) for k in big]
    assert coreset_floor(np.array([[2, 3], [4, 1]]), 0.5).shape == (2, 2)
    with pytest.raises(OverflowError, match="`k` up to 1000000000000000000 .* beyond int64"): coreset_floor(big, 1.0, c=2.0)
    with pytest.raises(OverflowError, match="overflows a float"): coreset_floor(10 ** 18, 1.0, c=1e300)

def test_coreset_floor_takes_python_ints_beyond_int64():
    "A Python int k (any size) is an integer episode index, as the docstring says: 10**30 is not refused as a non-integer."
    import decimal
    D = decimal.Decimal
    for k in (10 ** 19, 10 ** 30, 3 ** 70):
        for a in (0, 0.5, 1):
            n = coreset_floor(k, a)
            with decimal.localcontext() as ctx:
                ctx.prec = 80
                v = D(k) ** (1 + D(a)) * D(k).ln()
                assert type(n) is int and D(n - 1) ** 2 < v <= D(n) ** 2, (k, a, n)
        assert growth(k, 0.5) == pytest.approx(math.sqrt(float(k) ** 1.5 * math.log(k)), rel=1e-12)
        assert thinning_budget(k, 0.5) == pytest.approx(float(k) ** -1.5, rel=1e-12)
    assert coreset_floor(10 ** 18, 0.5) == coreset_floor(np.int64(10 ** 18), 0.5)
    with pytest.raises(OverflowError, match="`k`"): coreset_floor(10 ** 400, 0.5)
    with pytest.raises(ValueError, match="`k` must be >= 1"): coreset_floor(-10 ** 30, 0.5)
    with pytest.raises(TypeError, match="`k` must be an integer"): coreset_floor(1e30, 0.5)
