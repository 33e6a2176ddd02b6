"Property tests for the Stein kernel, KSD and the thinning algorithms (fresh random inputs every example)."
import numpy as np, pytest, torch
from hypothesis import given, settings, strategies as st, HealthCheck
from stein_thinning.thinning import thin as reference_thin
from ksrl.core import IMQ, RBF, stein_kernel_matrix, ksd, ksd_u, ksd_thin, ksd_thin_plain, stein_thin, thin_kernel_matrix
from ksrl.stein import stein_kernel, stein_kernel_autograd

SETTINGS = dict(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])  # reproducible
kernels = st.sampled_from([IMQ(), IMQ(c=0.5, beta=-0.3, lengthscale=2.0), IMQ(c=1.5, beta=-0.8, lengthscale=0.6),
                           RBF(), RBF(lengthscale=0.4), RBF(lengthscale=2.5)])

def problem(seed, n, d, shift=0.0, scale=1.0):
    r = np.random.default_rng(seed)
    x = r.normal(size=(n, d)) * scale + shift
    return x, -x  # target N(0, I)

@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), d=st.integers(1, 6), kern=kernels)
def test_closed_form_equals_autograd(seed, d, kern):
    g = torch.Generator().manual_seed(seed)
    x, y, sx, sy = (torch.randn(d, generator=g, dtype=torch.float64) * 2 for _ in range(4))
    torch.testing.assert_close(stein_kernel(kern, x, y, sx, sy), stein_kernel_autograd(kern, x, y, sx, sy), rtol=1e-9, atol=1e-11)

@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 12), m=st.integers(1, 12), d=st.integers(1, 5), kern=kernels)
def test_matrix_equals_pairwise(seed, n, m, d, kern):
    r = np.random.default_rng(seed)
    x, s, y, sy = r.normal(size=(n, d)), r.normal(size=(n, d)), r.normal(size=(m, d)), r.normal(size=(m, d))
    K = stein_kernel_matrix(x, s, kern, y, sy, block_bytes=int(r.integers(1, 4096)))
    T = lambda a: torch.from_numpy(a)
    loop = np.array([[stein_kernel(kern, T(x[i]), T(y[j]), T(s[i]), T(sy[j])).item() for j in range(m)] for i in range(n)])
    np.testing.assert_allclose(K, loop, rtol=1e-10, atol=1e-11)

@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), n=st.integers(2, 30), d=st.integers(1, 4), kern=kernels,
       eps_rel=st.sampled_from([0.0, 1e-3, 0.05, 0.5, 3.0]), floor_frac=st.floats(0, 1))
def test_ksd_thin_fast_equals_plain_and_guarantees(seed, n, d, kern, eps_rel, floor_frac):
    x, s = problem(seed, n, d, shift=0.3, scale=1.4)
    K = stein_kernel_matrix(x, s, kern)
    rho2 = K.sum() / n ** 2
    eps, floor = eps_rel * rho2, max(1, int(floor_frac * n))
    keep = ksd_thin(x, s, eps, kern, floor)
    np.testing.assert_array_equal(keep, ksd_thin_plain(x, s, eps, kern, floor))
    ksd2 = lambda idx: K[np.ix_(idx, idx)].sum() / len(idx) ** 2
    assert keep.dtype == np.int64 and keep.ndim == 1 and np.all(np.diff(keep) > 0) and len(keep) >= floor
    tol = 1e-12 * abs(rho2) + 1e-15
    if len(keep) < n: assert ksd2(keep) < rho2 + eps + tol
    if len(keep) > floor: assert min(ksd2(np.delete(keep, p)) for p in range(len(keep))) >= rho2 + eps - tol

@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), n=st.integers(5, 120), d=st.integers(1, 8), m=st.integers(1, 60), standardize=st.booleans())
def test_stein_thin_matches_stein_thinning(seed, n, d, m, standardize):
    x, _ = problem(seed, n, d, shift=0.5, scale=1.2)
    s = -x / 1.3
    ref = reference_thin(x, s, m, standardize=standardize, preconditioner="id").astype(np.int64)
    np.testing.assert_array_equal(stein_thin(x, s, m, standardize=standardize), ref)
    np.testing.assert_array_equal(stein_thin(x, s, m, standardize=standardize, max_matrix_bytes=0), ref)

def test_ksd_known_values():
    r = np.random.default_rng(0)
    x = r.normal(size=(40, 3))
    np.testing.assert_allclose(np.diag(stein_kernel_matrix(x, -x)), (x ** 2).sum(1) + 3, rtol=1e-12)
    K = stein_kernel_matrix(x, -x)
    np.testing.assert_allclose(ksd(x, -x), np.sqrt(K.sum()) / 40, rtol=1e-12)
    np.testing.assert_allclose(ksd_u(x, -x), (K.sum() - np.trace(K)) / (40 * 39), rtol=1e-12)

def test_numpy_and_torch_agree_and_inputs_untouched():
    x, s = problem(3, 25, 3, shift=0.2)
    x0 = x.copy()
    xt, stt = torch.from_numpy(x), torch.from_numpy(s)
    np.testing.assert_array_equal(ksd_thin(x, s, 0.01), ksd_thin(xt, stt, 0.01))
    np.testing.assert_array_equal(stein_thin(x, s, 7), stein_thin(xt, stt, 7))
    np.testing.assert_allclose(stein_kernel_matrix(x, s), stein_kernel_matrix(xt, stt).numpy())
    np.testing.assert_array_equal(x, x0)

def test_thin_kernel_matrix_leaves_matrix_alone():
    x, s = problem(4, 20, 2, shift=1.0)
    K = stein_kernel_matrix(torch.from_numpy(x), torch.from_numpy(s))
    K0 = K.clone()
    keep, ksd2 = thin_kernel_matrix(K, 0.0)
    torch.testing.assert_close(K, K0)
    np.testing.assert_allclose(ksd2, ksd(x[keep], s[keep]) ** 2, rtol=1e-9)

@pytest.mark.parametrize("call, match, exc", [
    (lambda x: ksd_thin(x, -x[:3], 0.1), "`score` must have the shape", ValueError),
    (lambda x: ksd_thin(x[None], -x[None], 0.1), "`x` must be 2-D", ValueError),
    (lambda x: ksd_thin(x[:0], -x[:0], 0.1), "n >= 1", ValueError),
    (lambda x: ksd_thin(np.where(x > 0.5, np.nan, x), -x, 0.1), "`x` contains NaN", ValueError),
    (lambda x: ksd_thin(x, np.where(x > 0.5, np.inf, x), 0.1), "`score` contains NaN or inf", ValueError),
    (lambda x: ksd_thin(x, -x, -0.1), "`eps`", ValueError),
    (lambda x: ksd_thin(x, -x, 0.1, min_size=0), "`min_size`", ValueError),
    (lambda x: ksd_thin(x, -x, 0.1, min_size=len(x) + 1), "`min_size`", ValueError),
    (lambda x: stein_thin(x, -x, 0), "`m`", ValueError),
    (lambda x: ksd(x.tolist(), -x), "`x` must be a numpy array or torch tensor", TypeError),
    (lambda x: ksd(x, -x, kernel="imq"), "`kernel`", TypeError),
    (lambda x: IMQ(lengthscale=-1.0), "`lengthscale`", ValueError),
    (lambda x: RBF(lengthscale=0), "`lengthscale`", ValueError),
    (lambda x: ksd_u(x[:1], -x[:1]), "at least 2 points", ValueError),
    (lambda x: ksd(x.astype(object), -x), "`x` must hold real numbers", TypeError),
    (lambda x: ksd(x, (x > 0)), "`score` must hold real numbers", TypeError),
    (lambda x: ksd_thin(x, -x, True), "`eps`", ValueError),
    (lambda x: ksd_thin(x, -x, 0.1, min_size=2.0), "`min_size`", ValueError),
])

def test_bad_input(call, match, exc):
    with pytest.raises(exc, match=match): call(np.random.default_rng(0).normal(size=(6, 2)))

def test_numpy_scalars_accepted():
    x, s = problem(6, 12, 2)
    np.testing.assert_array_equal(ksd_thin(x, s, np.float32(0.01), min_size=np.int64(3)), ksd_thin(x, s, 0.01, min_size=3))
    assert stein_thin(x, s, np.int32(4)).shape == (4,)

def test_ties_go_to_the_lowest_index():
    r = np.random.default_rng(5)
    x = r.normal(size=(10, 2)); x[3] = x[7] = [4.0, -3.0]  # two copies of an outlier
    np.testing.assert_array_equal(ksd_thin(x, -x, 1e6, min_size=9), np.delete(np.arange(10), 3))
    for _ in range(30):
        base = r.normal(size=(int(r.integers(3, 8)), 2))
        x = base[r.integers(0, len(base), size=int(r.integers(4, 16)))]
        floor = int(r.integers(1, len(x) + 1))
        np.testing.assert_array_equal(ksd_thin(x, -x, 0.1, min_size=floor), ksd_thin_plain(x, -x, 0.1, min_size=floor))


# --- the engine: shifts, overflow, dtypes and layouts, gradients, the lean path, threads -------------------------------
@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), d=st.integers(1, 6), kern=kernels, shift=st.sampled_from([1e3, 1e5, 1e6]))
def test_common_shift_changes_nothing(seed, d, kern, shift):
    x, s = problem(seed, 60, d)
    K0 = stein_kernel_matrix(x, s, kern)
    K1 = stein_kernel_matrix(x + shift, s, kern)
    assert np.abs(K1 - K0).max() <= 1e-8 * np.abs(K0).max()
    assert abs(ksd(x + shift, s, kern) - ksd(x, s, kern)) <= 1e-8 * ksd(x, s, kern)
    eps = 0.05 * ksd(x, s, kern) ** 2
    np.testing.assert_array_equal(ksd_thin(x + shift, s, eps, kern), ksd_thin(x, s, eps, kern))

def test_float32_keeps_its_accuracy_under_a_shift():
    x, s = problem(0, 300, 4)
    ref = ksd(x, s)
    got = ksd(torch.from_numpy(x + 1e3).float(), torch.from_numpy(s).float(), dtype=torch.float32)
    assert abs(got - ref) <= 1e-3 * ref

def test_fast_build_equals_the_plain_block():
    from ksrl.stein import _plain_block
    r = np.random.default_rng(3)
    for kern in (IMQ(), IMQ(c=0.6, beta=-0.7, lengthscale=1.3), RBF(lengthscale=0.7)):
        X, S, Y, SY = (torch.from_numpy(r.normal(size=(k, 5))) for k in (31, 31, 17, 17))
        c = X.mean(0)
        torch.testing.assert_close(stein_kernel_matrix(X, S, kern, Y, SY, block_bytes=64), _plain_block(kern, X - c, S, Y - c, SY),
                                   rtol=1e-11, atol=1e-12)

def test_overflow_is_an_error_not_a_short_selection():
    x, s = problem(1, 40, 3)
    with pytest.raises(ValueError, match="overflowed"): ksd_thin(x * 1e160, s * 1e160, 0.1, min_size=5)
    with pytest.raises(ValueError, match="overflowed"): stein_kernel_matrix(x * 1e160, s * 1e160)
    with pytest.raises(ValueError, match="overflowed"): stein_thin(x * 1e160, s * 1e160, 5)
    with pytest.raises(ValueError, match="`c`"): IMQ(c=1e200)
    with pytest.raises(ValueError, match="`lengthscale`"): RBF(lengthscale=1e-200)

def test_dtypes_and_numpy_layouts():
    x, s = problem(2, 30, 3)
    K = stein_kernel_matrix(x, s)
    with pytest.raises(TypeError, match="`dtype` must be a floating"): ksd_thin(x, s, 0.1, dtype=torch.int64)
    with pytest.raises(TypeError, match="`dtype` must be a floating"): ksd(x, s, dtype=torch.int32)
    np.testing.assert_allclose(stein_kernel_matrix(x[::-1], s[::-1]), K[::-1, ::-1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(stein_kernel_matrix(x.astype(">f8"), s.astype(">f8")), K, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(stein_kernel_matrix(x.astype(np.longdouble), s.astype(np.longdouble)), K, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(ksd_thin(x[:, ::-1], s[:, ::-1], 0.1), ksd_thin(np.ascontiguousarray(x[:, ::-1]), np.ascontiguousarray(s[:, ::-1]), 0.1))

def test_unavailable_device_is_a_clear_error():
    x, s = problem(2, 10, 2)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="`device` 'cuda' is not available"): ksd(x, s, device="cuda")
    with pytest.raises(ValueError, match="`device`"): ksd(x, s, device="nonsense")

@pytest.mark.parametrize("kern", [IMQ(), IMQ(beta=-0.4, lengthscale=1.6), RBF(lengthscale=0.8)])
def test_gradients(kern):
    g = torch.Generator().manual_seed(4)
    X, S, Y, SY = (torch.randn(k, 3, generator=g, dtype=torch.float64, requires_grad=True) for k in (5, 5, 4, 4))
    assert torch.autograd.gradcheck(lambda a, b, c, e: stein_kernel_matrix(a, b, kern, c, e), (X, S, Y, SY))
    assert torch.autograd.gradcheck(lambda a, b: ksd(a, b, kern), (X, S))
    assert torch.autograd.gradcheck(lambda a, b: ksd_u(a, b, kern), (X, S))
    assert torch.autograd.gradcheck(lambda a: ksd(a, -a, kern, standardize=True), (X,))

@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), n=st.integers(2, 60), d=st.integers(1, 5), kern=kernels,
       eps_rel=st.sampled_from([0.0, 0.01, 0.3, 3.0]), floor_frac=st.floats(0.0, 1.0))
def test_lean_path_equals_full_matrix(seed, n, d, kern, eps_rel, floor_frac):
    x, s = problem(seed, n, d, shift=0.5, scale=1.4)
    eps, floor = eps_rel * ksd(x, s, kern) ** 2, max(1, int(floor_frac * n))
    np.testing.assert_array_equal(ksd_thin(x, s, eps, kern, floor, max_matrix_bytes=0), ksd_thin(x, s, eps, kern, floor))

def test_thread_limit_restores_the_callers_setting():
    from ksrl.stein import thread_limit
    old = torch.get_num_threads()
    with thread_limit(1): assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == old
    x, s = problem(5, 50, 2)
    np.testing.assert_array_equal(ksd_thin(x, s, 0.1, threads=2), ksd_thin(x, s, 0.1, threads=1))
    assert torch.get_num_threads() == old

@pytest.mark.parametrize("kern", [IMQ(), IMQ(beta=-0.3, lengthscale=0.8), RBF(lengthscale=1.2)])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_compiled_loop_equals_torch_passes(kern, dtype, monkeypatch):
    import ksrl.stein as ks
    if not ks.HAVE_NUMBA: pytest.skip("numba is not installed: only the torch passes exist")
    x, s = problem(7, 45, 4)
    monkeypatch.setattr(ks, "USE_NUMBA", True); loop = stein_kernel_matrix(x, s, kern, dtype=dtype)
    monkeypatch.setattr(ks, "USE_NUMBA", False); passes = stein_kernel_matrix(x, s, kern, dtype=dtype)
    np.testing.assert_allclose(loop, passes, rtol=1e-10 if dtype == torch.float64 else 1e-5, atol=1e-12 if dtype == torch.float64 else 1e-5)

def test_finite_check_is_exact_when_the_sum_overflows():
    "The finite check first tries one sum; a finite array whose sum overflows must still pass, and any NaN/inf fail."
    from ksrl.stein import as_points_and_scores
    big = np.full((4, 3), 1e308)                       # every entry finite, the sum is inf
    xt, st_ = as_points_and_scores(big, -big)
    assert torch.isfinite(xt).all() and xt.shape == (4, 3)
    for bad in (np.nan, np.inf, -np.inf):
        x = big.copy(); x[2, 1] = bad
        with pytest.raises(ValueError, match="`x` contains NaN or inf"): as_points_and_scores(x, -big)
        with pytest.raises(ValueError, match="`score` contains NaN or inf"): as_points_and_scores(big, x)
    one = np.ones((4, 3)); one[0, 0] = 1e308; one[1, 0] = -1e308; one[3, 2] = np.nan   # inf - inf cancels nothing: NaN found
    with pytest.raises(ValueError, match="NaN or inf"): as_points_and_scores(one, one)


# --- the fused compiled build (one pass per tile) ---------------------------------------------------------------------
def _textbook(kern, x, s, y, sy):
    "The boxed formula pair by pair (broadcast differences), in float64: the reference the fused pass must equal."
    T = lambda a: torch.as_tensor(a).double()
    x, s, y, sy = map(T, (x, s, y, sy))
    return stein_kernel(kern, x[:, None], y[None], s[:, None], sy[None]).numpy()

@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 40), m=st.integers(1, 700), d=st.integers(1, 11), kern=kernels,
       dtype=st.sampled_from([torch.float64, torch.float32]), shift=st.sampled_from([0.0, 1e3]), on=st.booleans())
def test_fused_build_equals_the_textbook_formula(seed, n, m, d, kern, dtype, shift, on):
    from ksrl.stein import _numba_switch, _stein_matrix
    r = np.random.default_rng(seed)
    x, s, y, sy = (r.normal(size=(k, d)) * 1.4 for k in (n, n, m, m))
    x, y = x + shift, y + shift                             # far from the origin: the squared distance must not cancel
    T = lambda a: torch.from_numpy(a).to(dtype)
    with _numba_switch(on): K, rs = _stein_matrix(T(x), T(s), kern, T(y), T(sy), dtype=dtype, row_sums=True)
    ref = _textbook(kern, *(T(a) for a in (x, s, y, sy)))   # the same (rounded) inputs, in float64
    tol = (1e-11 if shift == 0 else 1e-9) if dtype == torch.float64 else (2e-5 if shift == 0 else 2e-3)
    assert K.dtype == dtype and np.abs(K.double().numpy() - ref).max() <= tol * np.abs(ref).max()
    np.testing.assert_allclose(rs.double().numpy(), K.double().numpy().sum(1), rtol=1e-5, atol=1e-6 * np.abs(ref).max() * m)

@pytest.mark.parametrize("kern", [IMQ(), IMQ(beta=-0.3), RBF(lengthscale=0.7)])
@pytest.mark.parametrize("dtype, scale", [(torch.float64, 1e160), (torch.float32, 1e20)])
def test_fused_build_overflow_is_the_named_error(kern, dtype, scale):
    from ksrl.stein import _numba_switch
    x, s = problem(3, 30, 4)
    for on in (True, False):
        with _numba_switch(on), pytest.raises(ValueError, match="overflowed"):
            stein_kernel_matrix(torch.from_numpy(x * scale).to(dtype), torch.from_numpy(s * scale).to(dtype), kern, dtype=dtype)

def test_fused_build_uses_threads_and_equals_one_thread():
    x, s = problem(8, 300, 6)
    np.testing.assert_array_equal(stein_kernel_matrix(x, s, threads=2), stein_kernel_matrix(x, s, threads=1))

def test_numba_off_by_environment_runs_the_torch_passes():
    "KSRL_NUMBA=0 in a fresh process: no compiled pass, the same matrix (to rounding) and the same selections."
    import subprocess, sys, os
    code = ("import numpy as np, ksrl.stein as ks; from ksrl.core import ksd_thin, stein_thin\n"
            "x = np.random.default_rng(0).normal(size=(200, 5)); K = ks.stein_kernel_matrix(x, -x)\n"
            "import sys; sys.stdout.buffer.write(np.concatenate([[float(ks.USE_NUMBA)], K.ravel()[:50], ksd_thin(x, -x, 0.1).astype(float)[:20], stein_thin(x, -x, 20).astype(float)]).tobytes())")
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "KSRL_NUMBA": "0"}, capture_output=True, check=True).stdout
    got = np.frombuffer(out, dtype=np.float64)
    x = np.random.default_rng(0).normal(size=(200, 5))
    assert got[0] == 0.0                                   # the switch read the environment
    np.testing.assert_allclose(got[1:51], stein_kernel_matrix(x, -x).ravel()[:50], rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(got[51:71], ksd_thin(x, -x, 0.1).astype(float)[:20])
    np.testing.assert_array_equal(got[71:], stein_thin(x, -x, 20).astype(float))


# --- faults found in review: each test is named for what it guards ---------------------------------------------------
@pytest.mark.parametrize("scale", [1e80, 1e100, 1e150])
@pytest.mark.parametrize("numba_on", [True, False])
def test_stein_thin_rows_overflow_is_the_named_error_not_wrong_indices(scale, numba_on):
    "At 1e80 the diagonal |s|² ~ 1e160 is finite but the rows overflow: stein_thin must raise, as ksd and ksd_thin do."
    from ksrl.stein import _numba_switch
    x, s = problem(11, 300, 4)
    with _numba_switch(numba_on):
        for kw in (dict(), dict(max_matrix_bytes=0)):
            with pytest.raises(ValueError, match="overflowed"): stein_thin(x * scale, s * scale, 10, **kw)
        with pytest.raises(ValueError, match="overflowed"): ksd_thin(x * scale, s * scale, 0.1, max_matrix_bytes=0)
    with pytest.raises(ValueError, match="overflowed"): ksd(x * scale, s * scale)

@pytest.mark.parametrize("kern", [IMQ(lengthscale="median"), IMQ(beta=-0.3, lengthscale="median"), RBF(lengthscale="median")])
def test_gradients_with_the_median_lengthscale(kern):
    "The median heuristic is a constant for autograd: gradients are those at the fixed lengthscale it picks (gradcheck)."
    import dataclasses
    from ksrl.stein import median_heuristic
    g = torch.Generator().manual_seed(9)
    X, S, Y, SY = (torch.randn(k, 3, generator=g, dtype=torch.float64, requires_grad=True) for k in (6, 6, 4, 4))
    assert torch.autograd.gradcheck(lambda b, c, e: stein_kernel_matrix(X, b, kern, c, e), (S, Y, SY))   # x in the graph
    assert torch.autograd.gradcheck(lambda b: ksd(X, b, kern), (S,))
    fixed = dataclasses.replace(kern, lengthscale=median_heuristic(X))
    assert torch.autograd.gradcheck(lambda a: stein_kernel_matrix(a, S, fixed, Y, SY), (X,))
    g_median = torch.autograd.grad(ksd(X, S, kern), X)[0]
    g_fixed = torch.autograd.grad(ksd(X, S, fixed), X)[0]
    torch.testing.assert_close(g_median, g_fixed, rtol=0, atol=0)


def test_a_subclass_of_a_built_in_kernel_gets_the_matrix_of_its_parent():
    "A RadialKernel subclass takes the plain path (the fast build is registered for IMQ and RBF only): it must still fill the matrix."
    import dataclasses
    @dataclasses.dataclass(frozen=True)
    class MyIMQ(IMQ): pass
    r = np.random.default_rng(4)
    x, s = r.normal(size=(37, 3)), r.normal(size=(37, 3))
    for out in (None, torch.empty(37, 37, dtype=torch.float64)):
        K = stein_kernel_matrix(x, s, MyIMQ(c=1.3, lengthscale=0.8), out=out)
        np.testing.assert_allclose(np.asarray(K), np.asarray(stein_kernel_matrix(x, s, IMQ(c=1.3, lengthscale=0.8))), rtol=1e-12, atol=1e-12)
