"""The clarity core against numerical integration, the paper's closed form and its stated numbers."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from clarity_gym import clarity as C

try:
    import mpmath  # comes with torch (through sympy)
except ImportError:  # pragma: no cover
    mpmath = None

unit = st.floats(0.0, 1.0)
rate = st.floats(0.0, 50.0)
decay = st.floats(0.0, 5.0)
horizon = st.floats(0.0, 20.0)
F64_MAX = float(np.finfo(np.float64).max)
F32_MAX = float(np.finfo(np.float32).max)
# gamma = C^2 / R overflows to inf for R = 1e-310 or C = 1e160: the step must stay a number in [0, 1]
extreme_rate = st.one_of(st.sampled_from([0.0, 5e-324, 1e-300, 1e-30, 1e30, 1e300, F64_MAX, math.inf]), st.floats(0.0, F64_MAX))
extreme = st.one_of(st.sampled_from([0.0, 5e-324, 1e-300, 1e-30, 1e30, 1e300, F64_MAX]), st.floats(0.0, F64_MAX))
extreme32 = st.one_of(st.sampled_from([0.0, 1.4e-45, 1e-30, 1e30, F32_MAX]), st.floats(0.0, F32_MAX, width=32))


def integrate(q0, gamma, Q, dt):
    sol = solve_ivp(lambda t, q: C.clarity_rate(q, gamma, Q), (0.0, dt), [q0], method="DOP853", rtol=1e-12, atol=1e-13)
    return sol.y[0, -1]


@settings(max_examples=60, deadline=None)
@given(unit, rate, decay, horizon)
def test_exact_step_matches_ode(q0, gamma, Q, dt):
    assert C.clarity_step(q0, gamma, Q, dt) == pytest.approx(integrate(q0, gamma, Q, dt), abs=1e-8)


@settings(max_examples=500, deadline=None)
@given(unit, st.one_of(rate, extreme_rate), st.one_of(decay, extreme), st.one_of(horizon, extreme), st.one_of(horizon, extreme))
def test_exact_step_composes(q0, gamma, Q, dt1, dt2):
    assume(math.isfinite(dt1 + dt2))
    with np.errstate(all="ignore"):
        two = C.clarity_step(C.clarity_step(q0, gamma, Q, dt1), gamma, Q, dt2)
        one = C.clarity_step(q0, gamma, Q, dt1 + dt2)
    assert two == pytest.approx(one, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(unit, st.floats(0.01, 10.0), st.floats(0.05, 10.0), st.floats(1e-4, 1.0), st.floats(0.0, 50.0))
def test_exact_step_matches_paper_closed_form(q0, Cgain, R, Q, t):
    gamma = C.information_rate(Cgain, R)
    assert C.clarity_step(q0, gamma, Q, t) == pytest.approx(C.closed_form_clarity(t, q0, Cgain, R, Q), abs=1e-9)


def test_special_cases_of_exact_step():
    # pure decay: dq/dt = -Q q^2  ->  q / (1 + Q q t)
    assert C.clarity_step(0.6, 0.0, 0.3, 2.0) == pytest.approx(0.6 / (1 + 0.3 * 0.6 * 2.0), rel=1e-14)
    assert C.clarity_decay(0.6, 0.3, 2.0) == pytest.approx(C.clarity_step(0.6, 0.0, 0.3, 2.0), rel=1e-15)
    # no decay: 1 - q = (1 - q0) / (1 + gamma t (1 - q0))
    assert 1 - C.clarity_step(0.2, 3.0, 0.0, 0.5) == pytest.approx(0.8 / (1 + 3.0 * 0.5 * 0.8), rel=1e-14)
    # q_inf is a fixed point, q = 1 is a fixed point without decay, q = 0 without information
    qi = C.steady_state_clarity(2.0, 0.001)
    assert C.clarity_step(qi, 2.0, 0.001, 100.0) == pytest.approx(qi, abs=1e-14)
    assert C.clarity_step(1.0, 2.0, 0.0, 10.0) == 1.0
    assert C.clarity_step(0.0, 0.0, 0.5, 10.0) == 0.0
    assert C.clarity_step(0.3, 2.0, 0.001, 0.0) == 0.3
    # converges to q_inf from below and above
    assert C.clarity_step(0.1, 2.0, 0.001, 1e4) == pytest.approx(qi, abs=1e-12)
    assert C.clarity_step(0.999, 2.0, 0.001, 1e4) == pytest.approx(qi, abs=1e-12)


def test_broadcasts_over_batch_and_cells():
    q = np.random.default_rng(0).uniform(size=(4, 5, 6))
    gamma = np.linspace(0, 3, 6)
    out = C.clarity_step(q, gamma, 0.01, 0.1)
    assert out.shape == (4, 5, 6)
    assert out[2, 3, 4] == pytest.approx(C.clarity_step(q[2, 3, 4], gamma[4], 0.01, 0.1), abs=0)


def test_torch_tensors_agree_with_numpy():
    torch = pytest.importorskip("torch")
    q = np.random.default_rng(1).uniform(size=(3, 7))
    g = np.random.default_rng(2).uniform(0, 5, size=(3, 7))
    g[0] = 0.0
    ref = C.clarity_step(q, g, 0.01, 0.3)
    out = C.clarity_step(torch.tensor(q), torch.tensor(g), 0.01, 0.3)
    assert isinstance(out, torch.Tensor)
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-14, atol=0)
    t_ref = C.time_to_clarity(q * 0.5, q, g, 0.01)
    t_out = C.time_to_clarity(torch.tensor(q * 0.5), torch.tensor(q), torch.tensor(g), 0.01)
    np.testing.assert_allclose(t_out.numpy(), t_ref, rtol=1e-12)


def test_paper_q_inf_fig1():
    # C = 1, R = 20, Q = 0.001: k = 1 / sqrt(0.02) = 7.0711, q_inf = k / (k + 1)
    k = 1 / math.sqrt(0.001 * 20)
    assert C.steady_state_clarity(C.information_rate(1.0, 20.0), 0.001) == pytest.approx(k / (k + 1), rel=1e-15)
    assert C.steady_state_clarity(C.information_rate(1.0, 20.0), 0.001) == pytest.approx(0.87610, abs=1e-5)


def test_paper_fig1_relative_gains():
    # Sec. IV-A: clarity rises 49.7 % for T in [10, 20] s and only 2.6 % for T in [160, 320] s.
    g = C.information_rate(1.0, 20.0)

    def q(t):
        return float(C.clarity_step(0.0, g, 0.001, t))

    assert (q(20) - q(10)) / q(10) == pytest.approx(0.497, abs=5e-4)
    assert (q(320) - q(160)) / q(160) == pytest.approx(0.026, abs=5e-4)


def test_steady_state_limits():
    assert C.steady_state_clarity(2.0, 0.0) == 1.0
    assert C.steady_state_clarity(0.0, 0.1) == 0.0
    assert C.steady_state_clarity(0.0, 0.0) == 0.0


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 0.95), st.floats(0.0, 0.95), st.floats(0.01, 20.0), st.floats(0.0, 1.0))
def test_time_to_clarity_round_trips(q0, qt, gamma, Q):
    t = C.time_to_clarity(q0, qt, gamma, Q)
    qi = C.steady_state_clarity(gamma, Q)
    if qt <= q0:
        assert t == 0.0
    elif qt >= qi:
        assert t == math.inf
    else:
        assert np.isfinite(t) and t >= 0
        assert C.clarity_step(q0, gamma, Q, t) == pytest.approx(qt, abs=1e-8)


def test_time_to_clarity_edges():
    qi = C.steady_state_clarity(2.0, 0.001)
    assert C.time_to_clarity(0.1, qi, 2.0, 0.001) == math.inf
    assert C.time_to_clarity(0.1, 0.99, 2.0, 0.001) == math.inf
    assert C.time_to_clarity(0.5, 0.4, 2.0, 0.001) == 0.0
    assert C.time_to_clarity(0.1, 0.5, 0.0, 0.001) == math.inf  # no information
    # Q = 0: exact inverse of 1 - q = (1 - q0) / (1 + gamma t (1 - q0))
    assert C.time_to_clarity(0.2, 0.6, 3.0, 0.0) == pytest.approx((1 / 0.4 - 1 / 0.8) / 3.0, rel=1e-12)
    out = C.time_to_clarity(np.array([0.1, 0.1, 0.9]), np.array([0.5, 0.99, 0.5]), 2.0, 0.001)  # q_inf = 0.978
    assert out[0] > 0 and np.isfinite(out[0]) and out[1] == math.inf and out[2] == 0.0


def test_gaussian_and_uniform_clarity():
    assert C.clarity_from_covariance(3.0) == pytest.approx(0.25)
    P = np.array([[2.0, 0.5], [0.5, 1.0]])
    assert C.clarity_from_covariance(P) == pytest.approx(1 / (1 + np.linalg.det(P)))
    # entropy of N(0, P) is 0.5 log((2 pi e)^n det P)  ->  the same clarity
    h = 0.5 * math.log((2 * math.pi * math.e) ** 2 * np.linalg.det(P))
    assert C.clarity_from_entropy(h, n=2) == pytest.approx(1 / (1 + np.linalg.det(P)), rel=1e-12)
    # uniform U(a, b): h = log(b - a)
    assert C.clarity_of_uniform(1.0, 4.0) == pytest.approx(C.clarity_from_entropy(math.log(3.0)), rel=1e-12)
    assert C.clarity_of_uniform(1.0, 4.0) == pytest.approx(1 / (1 + 9 / (2 * math.pi * math.e)), rel=1e-12)
    assert C.clarity_from_entropy(-math.inf) == 1.0 and C.clarity_from_entropy(math.inf) == 0.0


def test_error_lower_bound_is_attained_by_gaussian():
    # Theorem 1: det E[(X - E X)(X - E X)^T] >= 1/q - 1, equality for a Gaussian
    P = np.array([[1.5, 0.3], [0.3, 0.7]])
    assert C.error_lower_bound(C.clarity_from_covariance(P)) == pytest.approx(np.linalg.det(P), rel=1e-12)
    # a uniform has smaller clarity than the Gaussian of equal variance: the bound holds strictly
    var_uniform = 3.0**2 / 12
    assert var_uniform > C.error_lower_bound(C.clarity_of_uniform(0.0, 3.0))


def test_vector_case_reduces_to_scalar_and_matches_dotq():
    P = np.array([[2.0]])
    A = np.zeros((1, 1))
    Cm = np.array([[1.0]])
    R = np.array([[0.5]])
    Q = np.array([[0.001]])
    q0 = C.clarity_from_covariance(P)
    assert C.clarity_rate_vector(P, A, Cm, R, Q) == pytest.approx(C.clarity_rate(q0, 2.0, 0.001), rel=1e-12)
    exact = C.clarity_step(q0, 2.0, 0.001, 1.0)
    err = [abs(C.clarity_from_covariance(C.covariance_step(P, A, Cm, R, Q, 1.0, substeps=n)) - exact) for n in (16, 32, 64)]
    assert err[2] < 1e-7
    assert err[0] / err[1] > 10 and err[1] / err[2] > 10  # fourth-order convergence (ratio ~16)


def test_vector_clarity_rate_is_d_dt_of_det_clarity():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(3, 3))
    P = M @ M.T + np.eye(3)
    A = 0.1 * rng.normal(size=(3, 3))
    Cm = rng.normal(size=(2, 3))
    R = np.diag([0.5, 2.0])
    Q = 0.05 * np.eye(3)
    h = 1e-6
    Pdot = C.covariance_rate(P, A, Cm, R, Q)
    fd = (C.clarity_from_covariance(P + h * Pdot) - C.clarity_from_covariance(P - h * Pdot)) / (2 * h)
    assert C.clarity_rate_vector(P, A, Cm, R, Q) == pytest.approx(fd, rel=1e-6)


# --------------------------------------------------------------------------- extreme rates and dtypes
def reference_step(q0, gamma, Q, dt):
    """The Moebius form in 60-digit arithmetic (an infinite rate is the largest float64, as documented)."""
    with mpmath.workdps(60):
        q0, gamma, Q, dt = (mpmath.mpf(v) for v in (q0, min(gamma, F64_MAX), Q, dt))
        s = mpmath.sqrt(gamma * Q)
        tau = dt if s == 0 else mpmath.tanh(s * dt) / s
        gain = gamma * tau * (1 - q0)
        return float((q0 + gain) / (1 + gain + Q * tau * q0))


@settings(max_examples=400, deadline=None)
@given(unit, extreme_rate, extreme, extreme)
def test_exact_step_stays_in_unit_interval(q0, gamma, Q, dt):
    torch = pytest.importorskip("torch")
    with np.errstate(all="ignore"):
        outs = [
            C.clarity_step(q0, gamma, Q, dt),
            C.clarity_step(np.array([q0]), np.array([gamma]), Q, dt)[0],
            C.clarity_step(np.array([q0]), np.array([gamma]), np.array([Q]), np.array([dt]))[0],  # array Q, dt
            C.clarity_step(torch.tensor([q0], dtype=torch.float64), torch.tensor([gamma], dtype=torch.float64), Q, dt).item(),
        ]
    ref = reference_step(q0, gamma, Q, dt) if mpmath is not None else None
    for q in outs:
        assert np.isfinite(q) and 0.0 <= q <= 1.0
        assert ref is None or q == pytest.approx(ref, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(unit, st.one_of(extreme32, st.just(math.inf)), extreme32, extreme32)
def test_exact_step_stays_in_unit_interval_float32(q0, gamma, Q, dt):
    torch = pytest.importorskip("torch")
    q32, g32 = np.array([q0], np.float32), np.array([gamma], np.float32)
    with np.errstate(all="ignore"):
        outs = [
            C.clarity_step(q32, g32, np.float32(Q), np.float32(dt)),
            C.clarity_step(q32, g32, np.full(1, Q, np.float32), np.full(1, dt, np.float32)),
            C.clarity_step(torch.from_numpy(q32), torch.from_numpy(g32), Q, dt).numpy(),
            C.clarity_step(torch.from_numpy(q32), torch.from_numpy(g32), torch.tensor(Q), torch.tensor(dt)).numpy(),
        ]
    for q in outs:
        assert q.dtype == np.float32 and np.isfinite(q[0]) and 0.0 <= q[0] <= 1.0


@pytest.mark.parametrize("dt", [1e-290, 1e-3, 0.1, 10.0, 1e300])
@pytest.mark.parametrize("Q", [0.0, 1e-300, 0.001, 1.0, 1e270])
def test_infinite_rate_gives_full_clarity(Q, dt):
    torch = pytest.importorskip("torch")
    q = np.array([0.0, 0.3, 1.0])
    with np.errstate(over="ignore"):
        gamma = C.information_rate(1.0, 1e-310)  # C^2 / R overflows to inf
        assert np.all(C.clarity_step(q, np.inf, Q, dt) == 1.0) and np.all(C.clarity_step(q, gamma, Q, dt) == 1.0)
        assert np.all(C.clarity_step(q, np.inf, Q, 0.0) == q)  # no time, no change
    assert torch.all(C.clarity_step(torch.tensor(q), torch.tensor(math.inf, dtype=torch.float64), Q, dt) == 1.0)
    if dt >= 1e-30 and Q <= 1e23:  # float32: the same down to its own range
        t = C.clarity_step(torch.tensor(q, dtype=torch.float32), torch.full((3,), math.inf), Q, dt)
        assert t.dtype == torch.float32 and torch.all(t == 1.0)


def test_decay_overflow_stays_finite():
    torch = pytest.importorskip("torch")
    q = np.array([0.0, 1e-30, 0.5, 1.0])
    for Q, dt in [(1e300, 1e300), (1e30, 1e10), (F64_MAX, 2.0)]:
        with np.errstate(over="ignore"):
            for qq in (q, q.astype(np.float32), torch.tensor(q), torch.tensor(q, dtype=torch.float32)):
                out = np.asarray(C.clarity_decay(qq, Q, dt))
                assert out.dtype == np.asarray(qq).dtype and np.all((out >= 0) & (out <= 1)) and out[0] == 0.0
            assert np.all(np.isfinite(C.clarity_decay(q, np.full(4, Q), dt)))
            assert np.all(np.isfinite(C.clarity_step(q, 0.0, Q, dt)))


def test_information_rate_forms_c_squared_without_overflow():
    # C^2 overflows (or underflows) though C^2 / R does not
    assert C.information_rate(1e160, 1e100) == pytest.approx(1e220, rel=1e-15)
    assert C.information_rate(1e-200, 1e-300) == pytest.approx(1e-100, rel=1e-15)
    np.testing.assert_allclose(C.information_rate(np.array([1e160, 1e-200, 3.0]), np.array([1e100, 1e-300, 2.0])),
                               [1e220, 1e-100, 4.5], rtol=1e-15)
    with np.errstate(over="ignore"):
        assert C.information_rate(1e160, 1.0) == math.inf  # a rate that does overflow
    assert C.information_rate(3.0, 2.0) == 3.0 * 3.0 / 2.0


def test_infinite_rate_limits_of_the_other_functions():
    assert C.steady_state_clarity(math.inf, 0.001) == 1.0
    assert C.clarity_rate(1.0, math.inf, 0.01) == pytest.approx(-0.01)  # gamma (1 - q)^2 -> 0 at q = 1
    with np.errstate(over="ignore"):
        assert 0.0 <= C.time_to_clarity(0.1, 0.5, math.inf, 0.001) < 1e-300
        assert 0.0 < C.time_to_clarity(0.1, 0.5, 1e300, 1e10) < 1e-290  # gamma Q overflows


@settings(max_examples=200, deadline=None)
@given(unit, st.floats(1e-6, 1e4), st.floats(1e-6, 1e2), st.one_of(st.just(0.0), st.floats(1e-6, 1.0)))
def test_exact_step_is_bitwise_the_plain_formula_in_range(q0, gamma, Q, dt):
    # where nothing overflows (and s dt >= 2^-66) the overflow-safe evaluation is bitwise the textbook one
    q0, gamma, Q, dt = (np.float64(v) for v in (q0, gamma, Q, dt))
    s = np.sqrt(gamma * Q)
    tau = np.tanh(s * dt) / s
    gain = gamma * tau * (1.0 - q0)
    assert C.clarity_step(q0, gamma, Q, dt) == (q0 + gain) / (1.0 + gain + Q * tau * q0)
    assert C.clarity_step(q0, 0.0, Q, dt) == C.clarity_decay(q0, Q, dt)
    assert C.information_rate(math.sqrt(gamma), Q) == math.sqrt(gamma) * math.sqrt(gamma) / Q


@settings(max_examples=100, deadline=None)
@given(st.lists(extreme, min_size=1, max_size=5), st.floats(0.0, 5.0), st.floats(0.0, 2.0), st.integers(0, 2**32 - 1),
       st.sampled_from([np.float64, np.float32]))
def test_exact_step_at_a_few_rate_levels_is_bitwise_the_cellwise_step(values, Q, dt, seed, dtype):
    # levels=(values, which) evaluates tau at the levels only: the same numbers as tau cell by cell
    rng = np.random.default_rng(seed)
    which = rng.integers(0, len(values), 300)
    q = rng.uniform(0.0, 1.0, 300).astype(dtype)
    gamma = np.asarray(values)[which]
    with np.errstate(over="ignore"):  # gamma tau overflows for the largest rates, and is capped
        plain = C.clarity_step(q, gamma, Q, dt)
        np.testing.assert_array_equal(C.clarity_step(q, gamma, Q, dt, levels=(values, which)), plain)
        np.testing.assert_array_equal(C.clarity_step(q, gamma, Q, dt, levels=(values, which.astype(np.int8))), plain)


@pytest.mark.parametrize("levels", [False, True])
@pytest.mark.parametrize("shape", [(C.STEP_BLOCK + 1,), (3, 40, 70), (2 * C.STEP_BLOCK,)])
def test_a_large_step_in_blocks_is_bitwise_the_whole_step(shape, levels):
    # arrays over STEP_BLOCK elements are stepped block by block: the numbers of one whole-array step
    rng = np.random.default_rng(len(shape))
    n = int(np.prod(shape))
    values = np.array([0.0, 0.7, 3.1])
    which = rng.integers(0, 3, shape)
    q, gamma, Q = rng.uniform(0, 1, shape).astype(np.float32), values[which], rng.uniform(0, 0.2, shape)
    lv = (values, which) if levels else None
    whole = np.concatenate([C.clarity_step(q.reshape(-1)[i:i + 100], gamma.reshape(-1)[i:i + 100], Q.reshape(-1)[i:i + 100], 0.1)
                            for i in range(0, n, 100)]).reshape(shape)  # small pieces: never blocked
    for Qa in (Q, 0.03):
        ref = whole if Qa is Q else np.concatenate([C.clarity_step(q.reshape(-1)[i:i + 100], gamma.reshape(-1)[i:i + 100], 0.03, 0.1)
                                                    for i in range(0, n, 100)]).reshape(shape)
        out = C.clarity_step(q, gamma, Qa, 0.1, lv)
        assert out.shape == shape and out.dtype == np.float64
        np.testing.assert_array_equal(out, ref)


def test_in_blocks_cuts_the_first_long_axis_and_broadcasts_the_rest():
    # operands spanning the cut axis are cut, the ones that broadcast (size-1 axes, fewer axes, scalars,
    # None) pass whole: the result is bitwise one whole call, a torch operand takes one call
    from clarity_gym._backend import in_blocks

    rng = np.random.default_rng(0)
    f = lambda a, b, c, d: np.sqrt(a * b + c) if d is None else a  # noqa: E731
    for shape_a, shape_b, c in [((1, 300, 90), (90,), 0.5), ((40, 1, 500), (40, 7, 1), rng.uniform(size=(1, 7, 500))),
                                ((C.STEP_BLOCK * 3 + 5,), (), 2.0)]:
        a, b = rng.uniform(size=shape_a), rng.uniform(size=shape_b)
        np.testing.assert_array_equal(in_blocks(f, a, b, c, None), f(a, b, c, None))
    torch = pytest.importorskip("torch")
    t = torch.ones(3)
    assert in_blocks(lambda a, b: b, np.ones((1, 9000)), t) is t
