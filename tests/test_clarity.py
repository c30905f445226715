"""The clarity core against numerical integration, the paper's closed form and its stated numbers."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from clarity_gym import clarity as C

unit = st.floats(0.0, 1.0)
rate = st.floats(0.0, 50.0)
decay = st.floats(0.0, 5.0)
horizon = st.floats(0.0, 20.0)


def integrate(q0, gamma, Q, dt):
    sol = solve_ivp(lambda t, q: C.clarity_rate(q, gamma, Q), (0.0, dt), [q0], method="DOP853", rtol=1e-12, atol=1e-13)
    return sol.y[0, -1]


@settings(max_examples=60, deadline=None)
@given(unit, rate, decay, horizon)
def test_exact_step_matches_ode(q0, gamma, Q, dt):
    assert C.clarity_step(q0, gamma, Q, dt) == pytest.approx(integrate(q0, gamma, Q, dt), abs=1e-8)


@settings(max_examples=300, deadline=None)
@given(unit, st.floats(0.0, 1e6), st.floats(0.0, 1e6), st.floats(0.0, 1e6))
def test_exact_step_stays_in_unit_interval(q0, gamma, Q, dt):
    q = C.clarity_step(q0, gamma, Q, dt)
    assert np.isfinite(q) and 0.0 <= q <= 1.0


@settings(max_examples=300, deadline=None)
@given(unit, rate, decay, horizon, horizon)
def test_exact_step_composes(q0, gamma, Q, dt1, dt2):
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
