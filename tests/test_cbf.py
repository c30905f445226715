"""The clarity HOCBF of the landing task, its QP, and the landing policies (paper Sec. IV-D, Fig. 4)."""

import itertools
import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import minimize

import clarity_gym  # noqa: F401  (registers the env ids)
from agents import make_policy
from agents.cbf import (
    ACTIVE,
    BOUNDS,
    INACTIVE,
    INFEASIBLE,
    QP_STATUS,
    CBFQPPolicy,
    LandingCBF,
    NominalLandingPolicy,
    solve_cbf_qp,
)
from clarity_gym.clarity import clarity_rate
from clarity_gym.dynamics import rk4_step
from clarity_gym.envs.landing import LandingConfig, LandingModel, landing_barrier


# ------------------------------------------------------------------------------- Lie derivatives
def augmented_rhs(cbf, Q):
    """d/dt (x, q) = (f(x, u), gamma(x)(1-q)^2 - Q q^2), from the core dynamics and clarity modules."""

    def f(z, u):
        x, q = z[:6], z[6]
        gamma = cbf.C**2 / cbf.noise(x)
        return np.append(cbf.dynamics.f(x, u), clarity_rate(q, gamma, Q))

    return f


def random_states(rng, n):
    for _ in range(n):
        x = np.array(
            [
                rng.uniform(-3, 3),
                rng.uniform(0.3, 10.0),
                rng.uniform(-0.6, 0.6),
                rng.uniform(-2, 2),
                rng.uniform(-3, 3),
                rng.uniform(-2, 2),
            ]
        )
        yield x, rng.uniform(0.05, 0.99)


@pytest.mark.parametrize("Q", [0.001, 0.05])
def test_lie_derivatives_match_finite_differences_of_augmented_dynamics(Q):
    cfg = LandingConfig(Q=Q)
    cbf = LandingCBF.from_config(cfg)
    f = augmented_rhs(cbf, Q)
    rng = np.random.default_rng(0)
    T_max = cbf.dynamics.max_rotor_thrust
    eps = 2e-4
    for x, q in random_states(rng, 25):
        u = cbf.dynamics.from_rotor_thrusts(rng.uniform(0, T_max, 2))
        z0 = np.append(x, q)
        zp = rk4_step(f, z0, u, eps)
        zm = rk4_step(f, z0, u, -eps)
        hp, h0, hm = (landing_barrier(z[1], z[6]) for z in (zp, z0, zm))
        h, Lfh, Lf2h, LgLfh = cbf.lie_derivatives(x, q)
        assert h == pytest.approx(h0, abs=1e-14)
        assert Lfh == pytest.approx((hp - hm) / (2 * eps), rel=1e-6, abs=1e-8)
        hdd = Lf2h + LgLfh[0] * u[0] + LgLfh[1] * u[1]
        assert hdd == pytest.approx((hp - 2 * h0 + hm) / eps**2, rel=1e-4, abs=1e-5)


def test_lie_derivatives_isolate_the_clarity_terms():
    """At rest and level, dh/dt is the clarity rate alone and thrust enters only through u1 cos x3 / m."""
    cfg = LandingConfig()
    cbf = LandingCBF.from_config(cfg)
    x = np.array([0.0, 4.0, 0.3, 0.0, 0.0, 0.0])
    q = 0.4
    h, Lfh, _, LgLfh = cbf.lie_derivatives(x, q)
    gamma = cfg.C**2 / (cfg.R0 + cfg.R1 * 16.0)
    assert Lfh == pytest.approx(gamma * 0.6**2 - cfg.Q * 0.16, rel=1e-12)
    assert LgLfh[1] == 0.0
    assert LgLfh[0] == pytest.approx(8 * 4.0 / (4 + 16.0) ** 2 * math.cos(0.3) / cfg.mass, rel=1e-12)


def test_lie_derivative_first_order_matches_the_env_step():
    """The env's own step (exact clarity step, RK4 vehicle) moves h at the rate Lfh."""
    rng = np.random.default_rng(1)
    for x, q in random_states(rng, 10):
        cfg = LandingConfig(dt=1e-6, horizon=1.0, site_drift=False)  # one step is all the test takes
        model = LandingModel(cfg)
        cbf = LandingCBF.from_config(cfg)
        st = model.reset(np.random.default_rng(0), 1)
        st.x[0], st.q[0] = x, q
        st.h[0] = landing_barrier(x[1], q)
        nxt, *_ = model.step(st, rng.uniform(-1, 1, (1, 2)), np.random.default_rng(0))
        _, Lfh, _, _ = cbf.lie_derivatives(x, q)
        assert (nxt.h[0] - st.h[0]) / cfg.dt == pytest.approx(Lfh, rel=1e-4, abs=1e-6)


# ------------------------------------------------------------------------------------------ QP
def brute_force_qp(u_ref, a, b, lo, hi):
    """Exact reference for 2 variables: try every active set of {a.u = b, u_i = lo_i, u_i = hi_i}."""
    best, best_cost = None, math.inf
    cons = [(a, b)] + [(np.eye(2)[i], v) for i in range(2) for v in (lo[i], hi[i])]
    for k in range(3):
        for S in itertools.combinations(range(len(cons)), k):
            A = np.array([cons[j][0] for j in S]).reshape(k, 2)
            c = np.array([cons[j][1] for j in S])
            if k and np.linalg.matrix_rank(A) < k:
                continue
            # projection of u_ref onto the affine set A u = c
            u = u_ref if k == 0 else u_ref - A.T @ np.linalg.solve(A @ A.T, A @ u_ref - c)
            if a @ u >= b - 1e-9 and np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9):
                cost = np.sum((u - u_ref) ** 2)
                if cost < best_cost:
                    best, best_cost = u, cost
    return best


def random_qps(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        lo = rng.uniform(-1, 0.5, 2)
        hi = lo + rng.uniform(0.2, 2.0, 2)
        a = rng.normal(size=2)
        if rng.random() < 0.2:
            a[rng.integers(2)] = 0.0
        u_ref = rng.uniform(lo - 1, hi + 1)
        # b spread so all four outcomes occur
        box_max = np.sum(np.where(a > 0, a * hi, a * lo))
        b = box_max - rng.uniform(-0.5, 3.0)
        yield u_ref, a, b, lo, hi


def test_qp_matches_exact_reference_and_scipy_and_satisfies_kkt():
    seen = set()
    for u_ref, a, b, lo, hi in random_qps(400):
        u, status = solve_cbf_qp(u_ref, a, b, lo, hi)
        seen.add(status)
        assert np.all(u >= lo) and np.all(u <= hi)
        ref = brute_force_qp(u_ref, a, b, lo, hi)
        if status == INFEASIBLE:
            assert ref is None
            # least violating: a.u is the box maximum of a.u
            assert a @ u == pytest.approx(np.sum(np.where(a > 0, a * hi, a * lo)), abs=1e-12)
            continue
        assert ref is not None
        np.testing.assert_allclose(u, ref, atol=1e-7)
        sp = minimize(
            lambda v: 0.5 * np.sum((v - u_ref) ** 2),
            np.clip(u_ref, lo, hi),
            jac=lambda v: v - u_ref,
            bounds=list(zip(lo, hi)),
            constraints=[{"type": "ineq", "fun": lambda v: a @ v - b, "jac": lambda v: a}],
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 200},
        )
        np.testing.assert_allclose(u, sp.x, atol=1e-5)
        # KKT: u - u_ref = mu a + nu_lo - nu_hi, multipliers >= 0 and complementary.
        act_g = abs(a @ u - b) < 1e-8
        act_lo, act_hi = np.abs(u - lo) < 1e-8, np.abs(u - hi) < 1e-8
        cols = [a] if act_g else []
        cols += [np.eye(2)[i] for i in range(2) if act_lo[i]] + [-np.eye(2)[i] for i in range(2) if act_hi[i]]
        r = u - u_ref
        if cols:
            M = np.array(cols).T
            mult, *_ = np.linalg.lstsq(M, r, rcond=None)
            np.testing.assert_allclose(M @ mult, r, atol=1e-7)
            assert np.all(mult >= -1e-7)
        else:
            np.testing.assert_allclose(r, 0.0, atol=1e-12)
    assert seen == {INACTIVE, ACTIVE, BOUNDS, INFEASIBLE}


def test_qp_closed_form_is_the_half_space_projection():
    u, status = solve_cbf_qp([1.0, 1.0], [1.0, 1.0], 3.0, [0.0, 0.0], [5.0, 5.0])
    assert status == ACTIVE
    np.testing.assert_allclose(u, [1.5, 1.5])
    u, status = solve_cbf_qp([1.0, 1.0], [1.0, 1.0], 1.0, [0.0, 0.0], [5.0, 5.0])
    assert status == INACTIVE and np.array_equal(u, [1.0, 1.0])


def test_qp_u_independent_constraint_is_infeasible_or_inactive_and_never_crashes():
    u, status = solve_cbf_qp([0.2, 0.3], [0.0, 0.0], 1.0, [0.0, 0.0], [1.0, 1.0])
    assert status == INFEASIBLE and np.allclose(u, [0.2, 0.3])
    u, status = solve_cbf_qp([0.2, 0.3], [0.0, 0.0], -1.0, [0.0, 0.0], [1.0, 1.0])
    assert status == INACTIVE and np.allclose(u, [0.2, 0.3])
    u, status = solve_cbf_qp([3.0, -2.0], [0.0, 0.0], -1.0, [0.0, 0.0], [1.0, 1.0])
    assert status == BOUNDS and np.allclose(u, [1.0, 0.0])
    u, status = solve_cbf_qp([0.2, 0.3], [0.0, 0.0], 1e-12, [0.0, 0.0], [1.0, 1.0])  # within tolerance
    assert status in (BOUNDS, INFEASIBLE) and np.allclose(u, [0.2, 0.3])


def test_cbf_filter_reports_infeasibility_and_falls_back_to_full_thrust():
    """Diving at 10 m/s at 3 m with little clarity: no thrust can satisfy the HOCBF condition."""
    cfg = LandingConfig()
    cbf = LandingCBF.from_config(cfg)
    x = np.array([0.0, 3.0, 0.0, 0.0, -10.0, 0.0])
    T, info = cbf.filter(x, 0.2, np.array([0.5, 0.5]))
    assert QP_STATUS[info["status"]] == "infeasible"
    assert info["residual"] < 0 and info["h"] < 0
    np.testing.assert_allclose(T, cbf.dynamics.max_rotor_thrust)


def test_cbf_gains_are_validated():
    cfg = LandingConfig()
    with pytest.raises(ValueError, match="alpha1"):
        LandingCBF.from_config(cfg, alpha1=0.0)
    with pytest.raises(ValueError, match="alpha2"):
        LandingCBF.from_config(cfg, alpha2=float("nan"))
    with pytest.raises(ValueError, match="kp_x"):
        make_policy("landing-nominal", gym.make("ClarityLanding-v0"), gains={"kp_x": -1.0})


# ------------------------------------------------------------------------------------- closed loop
def rollout(env, policy, seed, options=None):
    obs, info = env.reset(seed=seed, options=options)
    policy.reset()
    statuses = []
    while True:
        action, _ = policy.predict(obs)
        obs, _, term, trunc, info = env.step(action)
        if isinstance(policy, CBFQPPolicy):
            statuses.append(int(policy.last_info["status"][0]))
        if term or trunc:
            return info, statuses


STARTS = [
    {"start": (0.0, 10.0)},
    {"start": (-3.0, 8.0), "start_velocity": (1.0, -1.0)},
    {"start": (4.0, 12.0), "start_velocity": (0.0, -2.0)},
    {"start": (1.0, 6.0), "start_velocity": (-1.0, 0.0), "site": "random"},
]


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("options", STARTS)
def test_cbf_keeps_h_nonnegative_and_lands(options, seed):
    env = gym.make("ClarityLanding-v0")
    policy = make_policy("cbf-qp", env)
    info, statuses = rollout(env, policy, seed, options)
    assert info["min_h"] >= 0.0 and not info["h_violated"]
    assert info["landed"] and not info["crashed"]
    assert INFEASIBLE not in statuses
    assert statuses.count(ACTIVE) + statuses.count(BOUNDS) > 0  # the filter did act
    # the landing error is of the order of the estimate's std at touchdown (sigma <= x2 / 2 = 0.1 m)
    assert info["landing_error"] < 0.5


def test_cbf_reports_infeasible_steps_in_closed_loop_and_falls_back_safely():
    """Diving at 10 m/s from 12 m, half a g of upward thrust cannot stop the vehicle in time: the QP turns
    infeasible, ``last_info`` says so, full thrust is applied, and the episode still ends in a landing."""
    env = gym.make("ClarityLanding-v0")
    policy = make_policy("cbf-qp", env)
    obs, _ = env.reset(seed=0, options={"start": (0.0, 12.0), "start_velocity": (0.0, -10.0)})
    seen_infeasible = False
    while True:
        action, _ = policy.predict(obs)
        if policy.last_info["status"][0] == INFEASIBLE:
            seen_infeasible = True
            assert policy.last_info["residual"][0] < 0
            np.testing.assert_allclose(action, [1.0, 1.0])
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    assert seen_infeasible and policy.status_counts[INFEASIBLE] > 0
    assert info["landed"] and not info["crashed"]


def test_nominal_violates_h_and_misses_where_cbf_does_not():
    env = gym.make("ClarityLanding-v0")
    nominal, cbf = make_policy("landing-nominal", env), make_policy("cbf-qp", env)
    errors = {"nominal": [], "cbf": []}
    for seed in range(3):
        info, _ = rollout(env, nominal, seed)
        assert info["hard_landing"] and info["h_violated"] and info["min_h"] < -0.05  # too fast at touchdown
        errors["nominal"].append(info["landing_error"])
        t_nominal = info["t"]
        info, _ = rollout(env, cbf, seed)
        assert info["landed"] and not info["h_violated"]
        errors["cbf"].append(info["landing_error"])
        assert info["t"] > t_nominal  # the CBF slows the descent down
    assert np.mean(errors["nominal"]) > 0.5 > np.mean(errors["cbf"]) * 2


def test_policy_spec_options_reach_the_policy():
    env = gym.make("ClarityLanding-v0")
    p = make_policy("cbf-qp:alpha1=0.5,alpha2=1,margin=0,descent_speed=2", env)
    assert (p.cbf.alpha1, p.cbf.alpha2, p.cbf.margin, p.gains.descent_speed) == (0.5, 1, 0, 2)
    assert make_policy("landing-nominal:kp_x=0.5", env).gains.kp_x == 0.5
    assert make_policy("cbf-qp", env, alpha2=3.0, gains={"kv_z": 2.0}).cbf.alpha2 == 3.0
    with pytest.raises(ValueError, match="alpha3"):
        make_policy("cbf-qp:alpha3=1", env)
    with pytest.raises(ValueError, match="alpha1"):
        make_policy("landing-nominal:alpha1=1", env)


def test_policies_act_on_batches_like_on_single_observations():
    env = gym.make("ClarityLanding-v0", obs_type="flat")
    policy = make_policy("cbf-qp", env)
    rng = np.random.default_rng(0)
    obs = np.stack([env.observation_space.sample() for _ in range(5)])
    obs[:, 1] = rng.uniform(0.5, 10, 5)
    batch, _ = policy.predict(obs)
    assert batch.shape == (5, 2) and batch.dtype == np.float32
    assert np.all(batch >= -1) and np.all(batch <= 1)
    for i in range(5):
        single, _ = policy.predict(obs[i])
        np.testing.assert_array_equal(single, batch[i])


def test_policy_rejects_nan_observation_and_non_landing_config():
    env = gym.make("ClarityLanding-v0")
    policy = make_policy("cbf-qp", env)
    obs, _ = env.reset(seed=0)
    obs["clarity"] = np.array([np.nan], np.float32)
    with pytest.raises(ValueError, match="finite"):
        policy.predict(obs)
    with pytest.raises(ValueError, match="LandingConfig"):
        NominalLandingPolicy(env.observation_space, env.action_space, config={"mass": 1.0})


def test_fig4_script_reproduces_the_paper_qualitatively(tmp_path):
    """Fig. 4: the nominal controller violates h and misses; the CBF-QP keeps h >= 0 and lands closer."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "fig4_landing.py"
    spec = importlib.util.spec_from_file_location("fig4_landing", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "fig4.png"
    summary = mod.main(["--seeds", "2", "--out", str(out)])
    assert out.stat().st_size > 10_000 and out.with_suffix(".csv").exists()
    assert summary["nominal"]["min_h"] < 0 <= summary["cbf"]["min_h"]
    assert summary["cbf"]["t_land"] > summary["nominal"]["t_land"]
    assert summary["cbf"]["final_clarity"] > summary["nominal"]["final_clarity"]
