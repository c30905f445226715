"""ClarityLanding-v0: spaces, checkers, the site filter against the clarity core, episodes, bad input."""

import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import clarity_gym
from clarity_gym.clarity import clarity_step, steady_state_clarity
from clarity_gym.envs.landing import LandingConfig, LandingModel, kalman_site_update, landing_barrier

ENV_ID = "ClarityLanding-v0"


def hover_action(env):
    cfg = env.unwrapped.config
    T_max = env.unwrapped.model.dynamics.max_rotor_thrust
    a = 2 * (cfg.mass * cfg.gravity / 2) / T_max - 1
    return np.array([a, a], np.float32)


def test_registered():
    assert ENV_ID in clarity_gym.ENV_IDS
    env = gym.make(ENV_ID)
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)


@pytest.mark.parametrize("obs_type", ["dict", "flat"])
def test_checkers_are_clean(obs_type):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(ENV_ID, obs_type=obs_type, render_mode="rgb_array").unwrapped, skip_render_check=False)
        sb3_check_env(gym.make(ENV_ID, obs_type=obs_type), warn=True)
    assert [str(w.message) for w in caught] == []


def test_reset_is_the_paper_start():
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs["state"], [0, 10, 0, 0, 0, 0])
    assert obs["site_estimate"][0] == 0.0 and obs["clarity"][0] == pytest.approx(0.1)
    assert info["sigma"] == pytest.approx(3.0)
    assert info["h"] == pytest.approx(0.1 - 4 / 104) and not info["h_violated"]
    assert info["site"] == 2.0 and info["landing_error"] == 2.0


def test_flat_observation_is_the_dict_concatenated():
    d, f = gym.make(ENV_ID), gym.make(ENV_ID, obs_type="flat")
    od, _ = d.reset(seed=3)
    of, _ = f.reset(seed=3)
    for _ in range(20):
        a = d.action_space.sample()
        od, *_ = d.step(a)
        of, *_ = f.step(a)
    np.testing.assert_array_equal(of, np.concatenate([od["state"], od["site_estimate"], od["clarity"]]))


def test_clarity_follows_the_exact_step_and_h_is_the_paper_constraint():
    env = gym.make(ENV_ID)
    cfg = env.unwrapped.config
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        x = env.unwrapped._state.x[0].copy()
        q = env.unwrapped._state.q[0]
        gamma = cfg.C**2 / (cfg.R0 + cfg.R1 * x[1] ** 2)
        _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert info["clarity"] == pytest.approx(float(clarity_step(q, gamma, cfg.Q, cfg.dt)), rel=1e-14)
        x2 = env.unwrapped._state.x[0, 1]
        assert info["h"] == pytest.approx(info["clarity"] - 4 / (4 + x2**2), rel=1e-14)
        assert info["sigma"] == pytest.approx(math.sqrt(1 / info["clarity"] - 1))
        if term or trunc:  # random thrusts may crash it: the episode ends there
            break


def test_clarity_rises_as_the_vehicle_descends():
    """Lower hover altitude -> lower R(x) -> more clarity after the same time."""
    q_end = []
    for alt in (10.0, 5.0, 1.0):
        env = gym.make(ENV_ID, start=(0.0, alt))
        env.reset(seed=0)
        for _ in range(100):
            _, _, _, _, info = env.step(hover_action(env))
        q_end.append(info["clarity"])
    assert q_end[0] < q_end[1] < q_end[2]


@pytest.mark.parametrize("overrides", [{}, {"Q": 0.5, "dt": 0.05, "R0": 1.0}])
def test_site_filter_error_variance_is_the_clarity_variance(overrides):
    """Over many envs the filter error has mean 0 and variance P = 1/q - 1 (a consistent filter)."""
    cfg = LandingConfig(start=(0.0, 2.0), site="random", **overrides)
    model = LandingModel(cfg)
    rng = np.random.default_rng(0)
    B = 4000
    st = model.reset(rng, B)
    a = np.zeros((B, 2))
    a[:] = 2 * (cfg.mass * cfg.gravity / 2) / model.dynamics.max_rotor_thrust - 1
    for k in range(1, 301):
        st, *_ = model.step(st, a, rng)
        if k in (1, 30, 300):
            err = st.estimate - st.site
            P = 1 / st.q[0] - 1
            se = math.sqrt(2 / B)  # std of the sample variance ratio
            assert np.mean(err**2) / P == pytest.approx(1.0, abs=4 * se)
            assert abs(np.mean(err)) < 4 * math.sqrt(P / B)


def test_kalman_update_without_information_only_predicts():
    """gamma = 0: clarity only decays, the gain is 0 and the estimate stays put."""
    q = 0.5
    q_next = float(clarity_step(q, 0.0, 0.01, 0.1))
    est = kalman_site_update(np.array([1.5]), q, q_next, np.array([3.0]), 0.01, 0.1, np.array([2.0]))
    np.testing.assert_allclose(est, [1.5], atol=1e-12)


def test_landing_is_reachable_within_the_constraint():
    """The documented landing altitude is chosen so that q_inf there exceeds the constraint's need."""
    cfg = LandingConfig()
    L = cfg.landing_altitude
    gamma = cfg.C**2 / (cfg.R0 + cfg.R1 * L**2)
    assert float(steady_state_clarity(gamma, cfg.Q)) > 4 / (4 + L**2)
    assert landing_barrier(L, float(steady_state_clarity(gamma, cfg.Q))) > 0


def test_free_fall_is_a_hard_landing_that_crashes():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    while True:
        obs, r, term, trunc, info = env.step(np.array([-1, -1], np.float32))
        assert r == pytest.approx(sum(v for k, v in info.items() if k.startswith("reward_")))
        if term or trunc:
            break
    assert term and info["hard_landing"] and info["crashed"] and not info["landed"]
    x = env.unwrapped.state.x[0]
    assert info["speed"] == pytest.approx(math.sqrt(2 * 9.81 * (10 - x[1])), rel=1e-6)
    assert info["speed"] > env.unwrapped.config.max_touchdown_speed
    assert info["reward_crash"] == -env.unwrapped.config.crash_cost and info["reward_landing"] == 0.0
    assert info["h_violated"]  # falling this fast outruns the information
    assert obs["state"][1] >= 0.0  # the observation stays inside its space


def test_a_slow_touchdown_lands_and_pays_its_speed():
    env = gym.make(ENV_ID, start=(2.0, 0.4), start_velocity=(0.0, -0.5))
    env.reset(seed=0)
    cfg = env.unwrapped.config
    hover = 2 * (cfg.mass * cfg.gravity / 2) / env.unwrapped.model.dynamics.max_rotor_thrust - 1
    while True:
        obs, r, term, trunc, info = env.step(np.array([hover, hover], np.float32))
        if term or trunc:
            break
    assert term and info["landed"] and not info["crashed"] and not info["hard_landing"]
    assert 0.4 < info["speed"] < cfg.max_touchdown_speed
    expected = cfg.landing_bonus * math.exp(-0.5 * (info["landing_error"] / cfg.error_scale) ** 2) - cfg.speed_cost * info["speed"]
    assert info["reward_landing"] == pytest.approx(expected)
    # the limit is a config key: a stricter one turns the same touchdown into a crash
    strict = gym.make(ENV_ID, start=(2.0, 0.4), start_velocity=(0.0, -0.5), max_touchdown_speed=0.3)
    strict.reset(seed=0)
    while True:
        *_, term, trunc, info = strict.step(np.array([hover, hover], np.float32))
        if term or trunc:
            break
    assert info["hard_landing"] and info["crashed"]


def test_info_says_whether_the_start_is_inside_the_safe_set():
    _, info = gym.make(ENV_ID).reset(seed=0)
    assert info["start_safe"] and info["h"] > 0
    _, info = gym.make(ENV_ID, start=(0.0, 4.0)).reset(seed=0)
    assert not info["start_safe"] and info["h"] < 0  # h(0) = 0.1 - 4/(4 + 16) < 0


def test_leaving_the_bounds_crashes():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    while True:
        _, r, term, trunc, info = env.step(np.array([1, 1], np.float32))  # full thrust up
        if term or trunc:
            break
    assert term and info["crashed"] and not info["landed"]
    assert info["reward_crash"] == -env.unwrapped.config.crash_cost


def test_truncates_at_the_horizon():
    env = gym.make(ENV_ID, horizon=0.5)
    env.reset(seed=0)
    for k in range(50):
        _, _, term, trunc, info = env.step(hover_action(env))
    assert trunc and not term and info["t"] == pytest.approx(0.5)


def test_seeded_episodes_are_reproducible():
    def run(seed):
        env = gym.make(ENV_ID)
        obs, _ = env.reset(seed=seed)
        out = [obs["site_estimate"].copy()]
        for _ in range(100):
            obs, *_ = env.step(hover_action(env))
            out.append(obs["site_estimate"].copy())
        return np.array(out)

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


def test_reset_options_change_the_task_but_not_the_spaces():
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0, options={"start": (-1.0, 5.0), "site": -3.0})
    assert obs["state"][:2].tolist() == [-1.0, 5.0] and info["site"] == -3.0
    with pytest.raises(ValueError, match="obs_type"):
        env.reset(options={"obs_type": "flat"})
    with pytest.raises(ValueError, match="colour"):
        env.reset(options={"colour": 1})


def test_random_site_is_drawn_from_the_prior():
    env = gym.make(ENV_ID, site="random")
    sites = [env.reset(seed=s)[1]["site"] for s in range(400)]
    assert np.mean(sites) == pytest.approx(0.0, abs=4 * 3 / 20)
    assert np.std(sites) == pytest.approx(3.0, rel=0.15)


@pytest.mark.parametrize(
    "key, value",
    [
        ("mass", -0.486),
        ("mass", float("nan")),
        ("inertia", 0.0),
        ("arm", float("inf")),
        ("gravity", -9.81),
        ("max_rotor_thrust", 1.0),  # cannot hover 0.486 kg
        ("max_rotor_thrust", -2.0),
        ("q0", 1.0),
        ("R0", 0.0),
        ("Q", -1e-3),
        ("dt", 0.0),
        ("landing_altitude", -0.1),
        ("start", (0.0, 0.1)),  # below the landing altitude
        ("start", (0.0, float("nan"))),
        ("site", 50.0),
        ("site", "somewhere"),
        ("obs_type", "pixels"),
        ("site_drift", 1),
    ],
)
def test_invalid_config_raises_naming_the_key_and_value(key, value):
    with pytest.raises(ValueError, match=key) as err:
        gym.make(ENV_ID, **{key: value})
    assert repr(value) in str(err.value)


def test_unknown_key_raises():
    with pytest.raises(ValueError, match="masss"):
        gym.make(ENV_ID, masss=1.0)


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf]])
def test_non_finite_action_raises(bad):
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite") as err:
        env.step(np.array(bad, np.float32))
    assert ("nan" if np.isnan(bad).any() else "inf") in str(err.value)


def test_wrong_action_shape_raises():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))


def test_rgb_array_frames_show_the_vehicle_moving():
    env = gym.make(ENV_ID, render_mode="rgb_array", render_size=160)
    env.reset(seed=0)
    f0 = env.render()
    for _ in range(80):
        env.step(np.array([-1, -1], np.float32))
    f1 = env.render()
    assert f0.shape == f1.shape == (160, 160, 3) and f0.dtype == np.uint8
    assert np.any(f0 != f1)
    env.close()


def test_env_pickles_after_rendering():
    env = gym.make(ENV_ID, render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    env.render()
    clone = pickle.loads(pickle.dumps(env))
    a = np.array([0.1, 0.2], np.float32)
    np.testing.assert_array_equal(clone.step(a)[0]["state"], env.step(a)[0]["state"])


def test_action_thrust_maps_are_inverse_and_span_the_rotor_range():
    from clarity_gym.envs.landing import action_to_thrusts, thrusts_to_action

    T_max = LandingConfig().make_dynamics().max_rotor_thrust
    a = np.random.default_rng(0).uniform(-1, 1, (50, 2))
    np.testing.assert_allclose(thrusts_to_action(action_to_thrusts(a, T_max), T_max), a, atol=1e-12)
    np.testing.assert_allclose(action_to_thrusts(np.array([[-1, 1], [-3, 3]]), T_max), [[0, T_max], [0, T_max]])


@pytest.mark.parametrize(
    "index, value, crashed",
    [(0, 10.5, True), (0, -10.5, True), (0, 9.9, False), (1, 15.5, True), (2, 1.6, True), (2, -1.5, False),
     (3, 20.5, True), (4, -20.5, True), (5, 51.0, True), (5, -49.0, False)],
)
def test_each_bound_is_enforced(index, value, crashed):
    model = LandingModel(LandingConfig())
    st = model.reset(np.random.default_rng(0), 1)
    st.x[0, index] = value
    m = model.metrics(st)
    assert bool(m["crashed"][0]) is crashed and not m["landed"][0]


def test_tracking_shaping_applies_below_its_altitude_only():
    """``tracking_cost`` charges ``|x1 - estimate| dt`` while ``x2 <= tracking_altitude`` and nothing above;
    the default (0) leaves the reward as it was."""
    from agents import make_policy

    env = gym.make(ENV_ID, tracking_cost=5.0, tracking_altitude=3.0)
    plain = gym.make(ENV_ID)
    policy = make_policy("cbf-qp", env)
    obs, _ = env.reset(seed=1)
    plain.reset(seed=1)
    charged = 0
    while True:
        a = policy.predict(obs)[0]
        obs, r, term, trunc, info = env.step(a)
        _, r_plain, *_ = plain.step(a)
        st = env.unwrapped.state
        expect = -5.0 * abs(st.x[0, 0] - st.estimate[0]) * 0.01 if st.x[0, 1] <= 3.0 else 0.0
        assert info["reward_tracking"] == pytest.approx(expect, abs=1e-12)
        assert r == pytest.approx(r_plain + expect, abs=1e-9)
        charged += expect < 0
        if term or trunc:
            break
    assert charged > 10
