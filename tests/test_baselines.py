"""Coverage baselines: greedy (Fig. 2 A), SMC ergodic with uniform (B) and clarity (C) targets."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from agents import make_policy
from agents.ergodic import CosineBasis, ErgodicPolicy, clarity_time_density, ergodic_metric
from agents.greedy import GreedyPolicy
from clarity_gym.clarity import closed_form_clarity, information_rate, steady_state_clarity
from clarity_gym.envs.coverage import obs_maps
from clarity_gym.grid import Grid


def rollout(env, policy, seed, steps):
    obs, _ = env.reset(seed=seed)
    policy.reset()
    acts, states, xs = [], [], []
    for _ in range(steps):
        a, st = policy.predict(obs, deterministic=True)
        acts.append(a)
        states.append(st)
        xs.append(obs["state"].copy())
        obs, _, _, _, info = env.step(a)
    rollout.last_info = info
    return np.array(acts), states, np.array(xs)


def loglog_slope(t, phi, lo, hi):
    m = (t >= lo) & (t <= hi)
    return np.polyfit(np.log(t[m]), np.log(phi[m]), 1)[0]


# ------------------------------------------------------------------------------------ SMC / metric
def test_basis_is_orthonormal_and_coefficients_are_exact():
    grid = Grid((40, 30), ((0.0, 2.0), (-1.0, 0.5)))
    b = CosineBasis(grid, (4, 3))
    fine = Grid((400, 300), grid.bounds)
    f = b(fine.centers())  # (400, 300, 4, 3)
    gram = np.einsum("xyij,xykl->ijkl", f, f) * fine.cell_area
    assert np.allclose(gram.reshape(12, 12), np.eye(12), atol=1e-4)
    # A density constant on the coarse cells: exact cell integrals agree with a fine quadrature.
    rng = np.random.default_rng(0)
    d = rng.uniform(0.0, 1.0, grid.shape)
    mu = b.coefficients(d)
    fine_d = np.repeat(np.repeat(d, 10, 0), 10, 1)
    fine_d = fine_d / (fine_d.sum() * fine.cell_area)
    ref = np.einsum("xy,xyij->ij", fine_d, f) * fine.cell_area
    assert np.allclose(mu, ref, atol=1e-4)
    assert np.allclose(b.coefficients(np.ones(grid.shape)), b.uniform_coefficients(), atol=1e-12)
    assert np.allclose(b.coefficients(np.zeros(grid.shape)), b.uniform_coefficients(), atol=1e-12)


def test_sobolev_weights():
    b = CosineBasis(Grid((10, 10)), 3)
    k2 = (np.arange(3)[:, None] ** 2 + np.arange(3)[None] ** 2) * math.pi**2
    assert np.allclose(b.weights, (1 + k2) ** -1.5)


def test_smc_uniform_metric_decays_like_t_to_minus_two_far_faster_than_a_random_walk():
    env = gym.make("ClarityCoverage-v0", grid_shape=(10, 10), horizon=1000.0, target="uniform", terminate_at_target=False)
    pol = make_policy("ergodic-uniform", env)
    obs, _ = env.reset(seed=0)
    t, phi = [], []
    for _ in range(10000):
        a, st = pol.predict(obs)
        obs, *_ = env.step(a)
        t.append(st["t"][0])
        phi.append(pol.ergodic_metric(st)[0])
    t, phi = np.array(t), np.array(phi)
    smc = loglog_slope(t, phi, 10, 1000)
    assert smc < -1.5, smc
    # A random walk at the same speed, in the same env, scored with the same metric.
    rng = np.random.default_rng(0)
    basis, mu = pol.basis, pol.basis.uniform_coefficients()
    obs, _ = env.reset(seed=0)
    C, rw = np.zeros(basis.modes), []
    for i in range(10000):
        C += 0.1 * basis(obs["state"].astype(np.float64))
        rw.append(ergodic_metric(C / (0.1 * (i + 1)), mu, basis.weights))
        th = rng.uniform(0, 2 * math.pi)
        obs, *_ = env.step(np.array([math.cos(th), math.sin(th)], np.float32))
    walk = loglog_slope(t, np.array(rw), 100, 1000)
    assert walk > -1.45, walk
    assert phi[-1] < 0.05 * rw[-1], (phi[-1], rw[-1])


def test_reflecting_walls_do_not_stick_where_the_naive_law_does():
    """With a very uneven clarity target (q_T = 0.9 in the strip at the x = 1 wall, 0.1 elsewhere) the
    naive law (the env clips the position) pins the robot against a wall; reflection does not."""
    env = gym.make("ClarityCoverage-v0", terminate_at_target=False, target_kwargs={"levels": (0.1, 0.1, 0.9)})
    pinned, deficit = {}, {}
    for wall in ("reflect", "clip"):
        pol = make_policy(f"ergodic-clarity:wall='{wall}'", env)
        _, _, xs = rollout(env, pol, 0, 500)
        step = np.linalg.norm(np.diff(xs, axis=0), axis=1)
        pinned[wall] = np.mean(step < 0.5 * pol.setup.max_speed * pol.setup.dt)
        deficit[wall] = rollout.last_info["mean_deficit"]
    assert pinned["clip"] > 0.3, pinned
    assert pinned["reflect"] < 0.05, pinned
    assert deficit["reflect"] < deficit["clip"] / 3, deficit


def test_twist_breaks_the_diagonal_symmetry_of_the_paper_setup():
    """Square, uniform target, start (0.2, 0.2): without the twist SMC never leaves the diagonal."""
    env = gym.make("ClarityCoverage-v0", terminate_at_target=False)
    _, _, xs = rollout(env, make_policy("ergodic-uniform:twist=0", env), 0, 300)
    assert np.array_equal(xs[:, 0], xs[:, 1])
    stuck = rollout.last_info["mean_deficit"]
    _, _, xs = rollout(env, make_policy("ergodic-uniform", env), 0, 300)
    assert np.max(np.abs(xs[:, 0] - xs[:, 1])) > 0.5
    assert rollout.last_info["mean_deficit"] < 0.5 * stuck, (rollout.last_info["mean_deficit"], stuck)


def test_reflected_step_stays_inside_and_keeps_speed_limit():
    env = gym.make("ClarityCoverage-v0")
    pol = make_policy("ergodic-uniform", env)
    st = pol.initial_state(4)
    st["t"][:] = 1.0
    st["C"][:] = np.random.default_rng(1).normal(size=st["C"].shape)
    pos = np.array([[0.0, 0.5], [1.0, 1.0], [0.001, 0.999], [0.5, 0.5]])
    u = pol.smc_step(pos, st)
    nxt = pos + u * pol.setup.dt
    assert np.all((nxt >= 0) & (nxt <= 1))
    assert np.all(np.linalg.norm(u, axis=1) <= pol.setup.max_speed + 1e-12)


# ------------------------------------------------------------------------------ clarity target density
def test_clarity_time_density_matches_inverse_closed_form():
    C, R, Q = 1.0, 0.5, 0.001
    gamma = float(information_rate(C, R))
    q_inf = float(steady_state_clarity(gamma, Q))
    rng = np.random.default_rng(0)
    q0 = rng.uniform(0.0, 0.5, (20, 20))
    qT = rng.uniform(0.0, 1.0, (20, 20))
    qT[0, :5] = [q_inf, 1.0, 0.999, q_inf + 1e-9, 0.99 * q_inf]  # at or above what the sensor reaches
    q0[0, :5] = 0.0
    qT[1, :3] = q0[1, :3]  # exactly at target
    T = clarity_time_density(q0, qT, gamma, Q, cap=0.99)
    assert np.all(np.isfinite(T)) and np.all(T >= 0)
    assert np.all(T[qT <= q0] == 0)
    goal = np.minimum(qT, 0.99 * q_inf)
    up = qT > q0
    assert np.allclose(closed_form_clarity(T[up], q0[up], C, R, Q), goal[up], atol=1e-9)
    # Capped targets all need the time to 0.99 q_inf, which is the largest weight.
    assert np.allclose(T[0, :5], T[0, 4]) and T[0, 4] == T.max()


def test_ergodic_clarity_target_is_computed_once_from_the_prior_by_default():
    env = gym.make("ClarityCoverage-v0")
    pol = make_policy("ergodic-clarity", env)
    _, states, _ = rollout(env, pol, 0, 60)
    assert np.array_equal(states[0]["mu"], states[-1]["mu"])
    q0, qT = obs_maps(env.reset(seed=0)[0], (50, 50))
    d = clarity_time_density(q0.astype(float), qT.astype(float), 2.0, 0.001)
    assert np.allclose(states[0]["mu"][0], pol.basis.coefficients(d))
    # q_T = 0.8 / 0.5 / 0.2 strips: the time weights fall from left to right.
    assert d[0, 0] > d[20, 0] > d[-1, 0] > 0
    pol = make_policy("ergodic-clarity:refresh=2.0", env)
    _, states, _ = rollout(env, pol, 0, 60)
    assert not np.allclose(states[0]["mu"], states[-1]["mu"])


# ----------------------------------------------------------------------------------------- greedy
def test_greedy_reaches_the_worst_cell_target_then_moves_on():
    target = np.full((20, 20), 0.2)
    target[15, 12] = 0.7  # the worst cell, far from the start
    env = gym.make("ClarityCoverage-v0", grid_shape=(20, 20), target=target, terminate_at_target=False)
    pol = make_policy("greedy", env)
    obs, _ = env.reset(seed=0)
    goals, qs = [], []
    for _ in range(200):
        a, st = pol.predict(obs)
        goals.append(int(st["goal"][0]))
        obs, *_ = env.step(a)
        qs.append(obs["clarity"].reshape(20, 20)[15, 12])
    worst = np.ravel_multi_index((15, 12), (20, 20))
    assert goals[0] == worst
    switch = next(i for i, g in enumerate(goals) if g != worst)
    # it hovered over the cell until its clarity reached the target, and only then re-picked
    assert qs[switch - 1] >= 0.7 > qs[switch - 2]
    centre = env.unwrapped.model.grid.centers()[15, 12]
    assert np.allclose(obs_state_at(env, pol, switch), centre, atol=1e-6)


def obs_state_at(env, pol, step):
    obs, _ = env.reset(seed=0)
    pol.reset()
    for _ in range(step):
        a, _ = pol.predict(obs)
        obs, *_ = env.step(a)
    return obs["state"]


def test_greedy_caps_unreachable_targets():
    env = gym.make("ClarityCoverage-v0", target="uniform", target_kwargs={"level": 1.0})
    pol = make_policy("greedy", env)
    assert isinstance(pol, GreedyPolicy)
    q_inf = steady_state_clarity(2.0, 0.001)
    assert pol.goal_clarity(np.array([1.0, 0.3])) == pytest.approx([0.99 * q_inf, 0.3])


# ------------------------------------------------------------------------------ the contract
@pytest.mark.parametrize("spec", ["greedy", "ergodic-uniform", "ergodic-clarity", "ergodic-clarity:refresh=1"])
def test_deterministic_and_batched_equals_single(spec):
    env = gym.make("ClarityCoverage-v0", start="random", grid_shape=(20, 20))
    a1, _, _ = rollout(env, make_policy(spec, env), 3, 40)
    a2, _, _ = rollout(env, make_policy(spec, env), 3, 40)
    assert np.array_equal(a1, a2)
    # Three envs, one batched policy vs three single ones.
    envs = [gym.make("ClarityCoverage-v0", start="random", grid_shape=(20, 20)) for _ in range(3)]
    obs = [e.reset(seed=s)[0] for e, s in zip(envs, (0, 1, 2))]
    batched = make_policy(spec, envs[0])
    singles = [make_policy(spec, e) for e in envs]
    for _ in range(40):
        stacked = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
        ab, _ = batched.predict(stacked)
        assert ab.shape == (3, 2)
        for i, (e, p) in enumerate(zip(envs, singles)):
            a, _ = p.predict(obs[i])
            np.testing.assert_allclose(ab[i], a, rtol=1e-6, atol=1e-7)
            obs[i] = e.step(a)[0]


def test_explicit_state_and_episode_start_follow_sb3():
    env = gym.make("ClarityCoverage-v0")
    pol = make_policy("ergodic-clarity", env)
    obs, _ = env.reset(seed=0)
    a0, st = pol.predict(obs, state=None, episode_start=np.array([True]))
    a1, st1 = pol.predict(obs, state=st)
    assert st1["t"][0] == pytest.approx(2 * env.unwrapped.config.dt)
    _, st2 = pol.predict(obs, state=st1, episode_start=np.array([True]))
    assert st2["t"][0] == pytest.approx(env.unwrapped.config.dt)


def test_dubins_env_gets_turn_rate_actions():
    env = gym.make("ClarityCoverage-v0", dynamics="dubins")
    for spec in ("greedy", "ergodic-clarity"):
        acts, _, xs = rollout(env, make_policy(spec, env), 0, 50)
        assert acts.shape == (50, 1) and np.all(np.abs(acts) <= 1)
        assert np.ptp(xs[:, 0]) > 0.1


def test_options_are_validated():
    env = gym.make("ClarityCoverage-v0")
    assert make_policy("ergodic-clarity:modes=10", env).basis.modes == (10, 10)
    assert make_policy("ergodic-uniform:modes=3x4", env).basis.modes == (3, 4)
    with pytest.raises(ValueError, match="bogus"):
        make_policy("ergodic-clarity:bogus=1", env)
    with pytest.raises(ValueError, match="wall"):
        make_policy("ergodic-clarity:wall=sticky", env)
    with pytest.raises(ValueError, match="modes"):
        make_policy("ergodic-uniform:modes=0", env)
    with pytest.raises(ValueError, match="cap"):
        make_policy("greedy:cap=2", env)
    with pytest.raises(ValueError, match="needs a one-robot coverage env"):
        ErgodicPolicy(env.observation_space, env.action_space, None)


# ------------------------------------------------------------------------------------- the scripts
def _script(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fig2_reproduces_the_papers_ordering(tmp_path, capsys):
    """Paper Fig. 2(d): C near 0 over t = 20-35 s, B overshoots above 0, greedy lags behind both."""
    facts = _script("fig2_coverage").main(["--out", str(tmp_path)])
    A, B, C = facts["greedy"], facts["ergodic-uniform"], facts["ergodic-clarity"]
    assert (tmp_path / "fig2_coverage.png").stat().st_size > 20_000
    assert abs(C["at"][25.0]) < 0.05 and C["band_span"][0] < 30 < C["band_span"][1]
    assert B["max"] > 0.15 and B["max"] > 2 * C["max"]
    assert A["max"] < -0.1 and all(A["at"][t] < min(B["at"][t], C["at"][t]) for t in (10.0, 25.0, 50.0))
    out = capsys.readouterr().out
    assert "t=50s" in out and "nan" not in out
    greedy = next(line for line in out.splitlines() if line.startswith("A: greedy"))
    assert greedy.count("never") == 2  # it never reaches mean(q - q_T) >= 0, nor the band around 0


def test_smc_benchmark_runs(capsys):
    seconds = _script("bench_smc").main(["--repeat", "50"])
    assert set(seconds) == {"ergodic-uniform", "ergodic-clarity"} and all(s > 0 for s in seconds.values())
    assert "smc_step" in capsys.readouterr().out


@pytest.mark.parametrize(
    "spec, named",
    [
        ("greedy:cap=nan", "'cap'.*nan"),
        ("greedy:tie_tol=abc", "'tie_tol'.*abc"),
        ("ergodic-uniform:s=nan", "'s'.*nan"),
        ("ergodic-uniform:twist=inf", "'twist'.*inf"),
        ("ergodic-uniform:modes=0x5", "'modes'.*0x5"),
        ("ergodic-clarity:refresh=abc", "'refresh'.*abc"),
    ],
)
def test_bad_option_values_are_value_errors_naming_the_option(spec, named):
    with pytest.raises(ValueError, match=named):
        make_policy(spec, gym.make("ClarityCoverage-v0"))


def test_bad_specs_and_observations_are_named():
    with pytest.raises(ValueError, match="policy spec.*None"):
        make_policy(None, gym.make("ClarityCoverage-v0"))
    ego = gym.make("ClarityCoverage-v0", obs_type="ego")
    for name in ("greedy", "ergodic-uniform", "ergodic-clarity"):
        with pytest.raises(ValueError, match=f"{name}.*dict observation.*obs_type"):
            make_policy(name, ego)
