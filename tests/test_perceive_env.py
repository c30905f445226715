"""ClarityPerceive-v0 / ClarityPerceiveDubins-v0: checkers, the paper's defaults, clarity dynamics,
rewards, info, config validation, rendering."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import clarity_gym
from clarity_gym.clarity import clarity_decay, closed_form_clarity
from clarity_gym.dynamics import DubinsBoat, OceanCurrent, SingleIntegrator
from clarity_gym.envs.perceive import ClarityPerceiveEnv

IDS = ["ClarityPerceive-v0", "ClarityPerceiveDubins-v0"]


def rollout(env, action, seed=0):
    obs, info = env.reset(seed=seed)
    total, infos = 0.0, [info]
    while True:
        obs, r, term, trunc, info = env.step(action)
        total += r
        infos.append(info)
        if term or trunc:
            return obs, total, infos


@pytest.mark.parametrize("env_id", IDS)
def test_registered_and_pass_checkers(env_id):
    assert env_id in clarity_gym.ENV_SPECS
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
        sb3_check_env(gym.make(env_id).unwrapped)


def test_defaults_are_the_papers_fig3():
    si = gym.make("ClarityPerceive-v0").unwrapped
    db = gym.make("ClarityPerceiveDubins-v0").unwrapped
    c = si.config
    assert c.bounds == ((-3.0, 3.0), (-3.0, 3.0))
    assert (c.region_low, c.region_high) == ((-1.0, 1.0), (1.0, 3.0))
    assert (c.C, c.R, c.Q, c.q0, c.horizon, c.q_star) == (1.0, 1.0, 0.001, 0.0, 10.0, 0.7)
    assert c.start == (-2.0, -2.0)
    assert si.model.dynamics == SingleIntegrator(2.0, "box", OceanCurrent(3.0, -0.5))
    assert db.model.dynamics == DubinsBoat(2.0, 1.0, OceanCurrent(3.0, -0.5))
    assert si.action_space.shape == (2,) and db.action_space.shape == (1,)
    obs, _ = db.reset(seed=0)
    np.testing.assert_allclose(obs["state"], [-2.0, -2.0, 0.0])
    assert obs["clarity"][0] == 0.0 and obs["time_to_go"][0] == pytest.approx(10.0)


def test_clarity_follows_exact_dynamics_inside_and_outside():
    """No current, robot parked inside the square: q(T) is the closed form; outside: pure decay."""
    inside = ClarityPerceiveEnv(current_shear=0.0, current_wy=0.0, start=(0.0, 2.0), q0=0.1, horizon=5.0)
    obs, total, infos = rollout(inside, np.zeros(2, np.float32))
    ref = closed_form_clarity(5.0, 0.1, 1.0, 1.0, 0.001)
    assert infos[-1]["q"] == pytest.approx(float(ref), abs=1e-9)
    assert total == pytest.approx(infos[-1]["q"] - 0.1, abs=1e-12)  # gain rewards telescope
    assert all(i["in_region"] for i in infos)
    outside = ClarityPerceiveEnv(current_shear=0.0, current_wy=0.0, start=(-2.0, -2.0), q0=0.6, horizon=4.0)
    _, _, infos = rollout(outside, np.zeros(2, np.float32))
    assert infos[-1]["q"] == pytest.approx(float(clarity_decay(0.6, 0.001, 4.0)), abs=1e-9)
    assert not infos[-1]["is_success"]


def test_terminal_reward_and_success_flag():
    env = ClarityPerceiveEnv(reward="terminal", current_shear=0.0, current_wy=0.0, start=(0.0, 2.0), q_star=0.5)
    obs, total, infos = rollout(env, np.zeros(2, np.float32))
    assert total == pytest.approx(infos[-1]["q"])
    assert infos[-1]["is_success"] and infos[-1]["reached"]
    assert infos[1]["is_success"] is False and infos[0]["is_success"] is False  # in every info, True only at the end
    assert len(infos) - 1 == env.config.n_steps == 200
    assert obs["time_to_go"][0] == pytest.approx(0.0, abs=1e-6)


def test_current_pushes_robot_and_domain_is_a_wall():
    env = ClarityPerceiveEnv(start=(0.0, 2.0))
    env.reset(seed=0)
    obs, *_ = env.step(np.array([-1.0, 0.0], np.float32))  # w_x = 6 > 2: drifts right anyway
    assert obs["state"][0] > 0.0
    obs, _, _ = rollout(env, np.array([1.0, 1.0], np.float32))  # pushed into the top-right corner
    np.testing.assert_allclose(obs["state"], [3.0, 3.0])


def test_dubins_heading_wraps():
    env = gym.make("ClarityPerceiveDubins-v0")
    obs, _ = env.reset(seed=0)
    for _ in range(120):
        obs, *_ = env.step(np.array([1.0], np.float32))
        assert -math.pi <= obs["state"][2] <= math.pi
        assert env.observation_space.contains(obs)


def test_random_start_and_reset_options():
    env = ClarityPerceiveEnv(start="random")
    a, _ = env.reset(seed=1)
    b, _ = env.reset(seed=1)
    c, _ = env.reset(seed=2)
    assert np.array_equal(a["state"], b["state"]) and not np.array_equal(a["state"], c["state"])
    obs, _ = env.reset(options={"q0": 0.4, "start": (1.0, 1.0)})
    assert obs["clarity"][0] == pytest.approx(0.4) and np.allclose(obs["state"], [1.0, 1.0])
    with pytest.raises(ValueError, match="dynamics"):
        env.reset(options={"dynamics": "dubins"})


@pytest.mark.parametrize(
    "kwargs, key",
    [({"q_star": 1.5}, "q_star"), ({"q_star": -0.1}, "q_star"), ({"q0": 2.0}, "q0"), ({"horizon": 0.0}, "horizon"),
     ({"start": (5.0, 0.0)}, "start"), ({"dynamics": "car"}, "dynamics"), ({"bounds": ((1.0, -1.0), (0.0, 1.0))}, "bounds"),
     ({"region_low": (1.0, 1.0), "region_high": (0.0, 3.0)}, "region"), ({"R": 0.0}, "R"), ({"reward": "dense"}, "reward"),
     ({"speed": 1.0}, "speed")],
)
def test_bad_config_raises_naming_key(kwargs, key):
    with pytest.raises(ValueError, match=key):
        gym.make("ClarityPerceive-v0", **kwargs)


def test_bad_actions_raise():
    env = ClarityPerceiveEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))


def test_render_rgb_array():
    env = gym.make("ClarityPerceiveDubins-v0", render_mode="rgb_array", render_size=120)
    env.reset(seed=0)
    env.step(np.array([0.5], np.float32))
    frame = env.render()
    assert frame.shape == (120, 120 + 12, 3) and frame.dtype == np.uint8
    assert frame.std() > 0


def test_perceive_command_end_to_end(tmp_path, capsys):
    from clarity_gym.cli import main

    args = ["perceive", "--grid", "21x21", "--q-points", "11", "--dt", "0.2", "--cache-dir", str(tmp_path / "c"),
            "--out", str(tmp_path / "o"), "--no-progress", "--q-star", "0.75"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "V(0, x0=(-2.0, -2.0), q0=0.0)" in out and "HJB closed loop" in out and "q* = 0.75" in out
    assert (tmp_path / "o" / "domain_single_integrator.png").stat().st_size > 5_000
    data = np.load(tmp_path / "o" / "value_single_integrator.npz")
    assert data["V0"].shape == (21, 21, 11) and data["clarity"].shape == (201,)
    assert main(args) == 0 and "cache" in capsys.readouterr().out  # second run loads the solve
    assert main(["perceive", "--grid", "21x21x5", "--no-progress", "--no-cache"]) == 2  # grid does not fit
    # Dubins with held turns, closed loop by a beam-search plan: the plan's clarity is reached in the env
    dub = ["perceive", "--vehicle", "dubins", "--grid", "15x15x12", "--q-points", "6", "--turn-steps", "2",
           "--beam", "20", "--no-cache", "--no-progress", "--out", str(tmp_path / "d")]
    assert main(dub) == 0
    out = capsys.readouterr().out
    assert "39 steps of 0.262" in out  # 2 pi / 12 headings / 2 turn steps
    assert "beam-search plan, width 20" in out
    assert main([*dub[:-2], "--dt", "0.1"]) == 2  # turns held 2 steps of 0.1 s would end off the heading nodes
    assert "whole number" in capsys.readouterr().err


def test_fig3_script_small(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "fig3_perceive.py"
    spec = importlib.util.spec_from_file_location("fig3_perceive", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    argv = ["--si-grid", "21x21", "--si-q-points", "11", "--dubins-grid", "13x13x8", "--dubins-q-points", "6",
            "--dt", "0.2", "--beam", "50", "--cache-dir", str(tmp_path / "cache"), "--no-progress",
            "--out", str(tmp_path / "fig3.png")]
    res = mod.main(argv)
    assert (tmp_path / "fig3.png").stat().st_size > 20_000
    assert set(res) == {"single integrator", "Dubins boat"}
    for r in res.values():
        assert 0.0 < r["qT"] < 1.0 and 0.0 < r["v0"] < 1.0 and not r["cached"]
    out = capsys.readouterr().out
    assert "closed-loop q(T)" in out and out.count("solved in") == 2 and "cache" not in out
    # the second run solves nothing: it says where the value came from, not a solve time
    again = mod.main([*argv, "--beam", "1"])
    assert all(r["cached"] for r in again.values())
    out = capsys.readouterr().out
    assert out.count("value from the cache") == 2 and "solved in" not in out


def test_env_integrates_the_rate_along_a_step_that_crosses_the_square_edge():
    """Half of this step lies inside the square: the env's clarity is the exact two-piece composition."""
    import gymnasium as gym
    import numpy as np
    import pytest

    from clarity_gym.clarity import clarity_step

    kw = dict(current_shear=0.0, current_wy=0.0, start=(-1.05, 2.0), q0=0.2, dt=0.05)
    env = gym.make("ClarityPerceive-v0", **kw)
    env.reset(seed=0)
    obs, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))  # 2 m/s: inside from t = 0.025 s on
    exact = clarity_step(clarity_step(0.2, 0.0, 0.001, 0.025), 1.0, 0.001, 0.025)
    assert float(obs["clarity"][0]) == pytest.approx(float(exact), abs=1e-7)
    coarse = gym.make("ClarityPerceive-v0", rate_samples=1, **kw)  # one midpoint sample: all inside
    coarse.reset(seed=0)
    obs1, *_ = coarse.step(np.array([1.0, 0.0], dtype=np.float32))
    assert float(obs1["clarity"][0]) == pytest.approx(float(clarity_step(0.2, 1.0, 0.001, 0.05)), abs=1e-7)
    with pytest.raises(ValueError, match="rate_samples"):
        gym.make("ClarityPerceive-v0", rate_samples=0)
