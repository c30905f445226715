"""ClarityPersistentTeam-v0: a team on batteries sharing a station that charges one robot at a time."""

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from clarity_gym.envs.team.parallel import parallel_env
from clarity_gym.envs.team.persistent import PersistentTeamConfig

SMALL = dict(grid_shape=(8, 8), horizon=5.0, charge_rate=0.25)
ID = "ClarityPersistentTeam-v0"


@pytest.mark.parametrize("start", [(0.6, 0.5), "random"])
def test_one_robot_is_the_single_env_step_for_step(start):
    kw = dict(SMALL, horizon=60.0, battery_capacity=3.0)
    a = gym.make(ID, n_robots=1, start=start if start == "random" else [start], **kw)
    b = gym.make("ClarityPersistent-v0", start=start, **kw)
    oa, ia = a.reset(seed=4)
    ob, ib = b.reset(seed=4)
    rng = np.random.default_rng(0)
    ended = False
    for t in range(400):
        for k in ob:
            assert np.array_equal(oa[k], ob[k]), k
        for k in ib:  # the team's lowest charge is "soc_min" (the observation is named "soc")
            assert np.array_equal(ia["soc_min" if k == "soc" else k], ib[k]), k
        if ended:
            break
        act = rng.uniform(-1, 1, 2) if t % 50 < 30 else -np.sign(oa["state"][:2]) * (t % 3 != 0)  # visit the station
        oa, ra, ta, tra, ia = a.step(act[None].astype(np.float32))
        ob, rb, tb, trb, ib = b.step(act.astype(np.float32))
        assert (ra, ta, tra) == (rb, tb, trb)
        assert ia["time_waiting"] == 0.0
        ended = ta or tra


def test_the_queue_charges_one_robot_at_a_time_first_come_first_served():
    cfg = PersistentTeamConfig(**SMALL, n_robots=3, start=[(0.3, 0.3), (0.0, 0.0), (0.0, 0.01)], soc0=0.5)
    env = gym.make(ID, config=cfg)
    env.reset(seed=0)
    gain = (cfg.charge_rate - cfg.p_idle / cfg.battery_capacity) * cfg.dt
    drain = cfg.p_idle * cfg.dt / cfg.battery_capacity
    hold = np.zeros((3, 2), np.float32)
    for k in range(1, 4):  # robots 1 and 2 arrived together: robot 1 (lower index) charges, robot 2 waits
        _, _, _, _, info = env.step(hold)
        assert info["soc_robot_1"] == pytest.approx(0.5 + k * gain)
        assert info["soc_robot_2"] == pytest.approx(0.5 - k * drain)
        assert info["time_waiting_robot_2"] == pytest.approx(k * cfg.dt) and info["time_charging_robot_2"] == 0.0
    # robot 0 arrives later; robot 1 leaves: robot 2 (queued first) charges, robot 0 waits
    act = np.zeros((3, 2), np.float32)
    env.unwrapped._state.x[0, 0] = (0.0, -0.01)  # teleport robot 0 onto the station
    env.unwrapped._state.x[0, 1] = (0.5, 0.5)  # and robot 1 away
    for _ in range(3):
        s = env.unwrapped.state.soc.copy()
        _, _, _, _, info = env.step(act)
        charged = env.unwrapped.state.soc - s > 0
        assert charged[0].tolist() == [False, False, True]
    assert info["time_waiting_robot_0"] == pytest.approx(3 * cfg.dt)
    # many robots on the station: exactly one charges every step
    cfg5 = PersistentTeamConfig(**SMALL, n_robots=5, start=[(0.0, 0.01 * i) for i in range(5)], soc0=0.5)
    env = gym.make(ID, config=cfg5)
    env.reset(seed=0)
    for _ in range(10):
        s = env.unwrapped.state.soc.copy()
        env.step(np.zeros((5, 2), np.float32))
        assert (env.unwrapped.state.soc - s > 0).sum() == 1


def test_depletion_of_any_robot_ends_the_episode():
    cfg = PersistentTeamConfig(**{**SMALL, "horizon": 100.0}, n_robots=2, start=[(0.0, 0.0), (0.9, 0.9)], battery_capacity=3.0)
    env = gym.make(ID, config=cfg)
    env.reset(seed=0)
    act = np.array([[0, 0], [1, 0]], np.float32)  # robot 0 hovers on the station, robot 1 flies away
    for _ in range(2000):
        _, r, term, trunc, info = env.step(act)
        if term:
            break
    assert term and not trunc and info["depleted"] and info["depleted_robot_1"] and not info["depleted_robot_0"]
    assert info["soc_robot_1"] == 0.0 and info["reward_depletion"] == -cfg.depletion_penalty


@pytest.mark.parametrize("obs_type", ["dict", "ego", "flat", "ego_flat"])
def test_checkers_clean(obs_type):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(ID, obs_type=obs_type, **SMALL)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(gym.make(ID, obs_type=obs_type, **SMALL).unwrapped)
    _, info = env.reset(seed=0)
    _, _, _, _, info2 = env.step(env.action_space.sample())
    assert sorted(info2) == sorted(info)
    for k in ("soc_robot_2", "depleted", "time_charging_robot_0", "time_waiting_robot_1"):
        assert k in info


@pytest.mark.parametrize("obs_type", ["ego", "dict"])
def test_pettingzoo_parallel_api(obs_type):
    from pettingzoo.test import parallel_api_test

    env = parallel_env(ID, obs_type=obs_type, **SMALL)
    with pytest.warns(UserWarning, match="not config keys"):  # the API test resets with options={"options": 1}
        parallel_api_test(env, num_cycles=60)
    obs, infos = env.reset(seed=0)
    assert obs["robot_0"]["soc"].shape == (1,) and "soc_robot_1" in infos["robot_0"]


def test_vector_env_matches_single_envs():
    kw = dict(SMALL, battery_capacity=3.0)
    venv = gym.make_vec(ID, num_envs=2, dtype="float64", **kw)
    envs = [gym.make(ID, **kw) for _ in range(2)]
    vo, _ = venv.reset(seed=5)
    so = [e.reset(seed=5 + i)[0] for i, e in enumerate(envs)]
    rng = np.random.default_rng(1)
    for _ in range(40):
        for i in range(2):
            for k in so[i]:
                assert np.array_equal(vo[k][i], so[i][k]), k
        act = rng.uniform(-1, 1, (2, 3, 2)).astype(np.float32)
        vo, vr, vt, vtr, vinfo = venv.step(act)
        for i, e in enumerate(envs):
            o, r, t, tr, info = e.step(act[i])
            assert r == vr[i] and info["soc_robot_2"] == vinfo["soc_robot_2"][i]
            so[i] = o
    with pytest.raises(ValueError, match="robot_rows"):
        gym.make_vec(ID, num_envs=3, robot_rows=True, **kw)


@pytest.mark.parametrize("overrides, key", [
    (dict(station=(1.5, 0.2)), "station"),
    (dict(battery_capacity=1.0), "battery_capacity"),
    (dict(charge_rate=0.001), "charge_rate"),
    (dict(charge_radius=0.0), "charge_radius"),
    (dict(return_margin=-0.1), "return_margin"),
    (dict(soc0=1.5), "soc0"),
    (dict(max_speed=[0.5, 0.5, 0.003], start=[(0.9, 0.9)] * 3), "battery_capacity"),
    (dict(n_robots=0), "n_robots"),
    (dict(dynamics="dubins"), "dynamics"),
])
def test_bad_keys_name_the_key(overrides, key):
    with pytest.raises(ValueError, match=f"'{key}'"):
        gym.make(ID, **{**SMALL, **overrides})


@pytest.mark.parametrize("stations", [(0.0, 0.0), [(0.0, 0.0), (1.0, 1.0), (0.5, 0.5)]], ids=["one", "three"])
def test_the_queue_on_random_batches_matches_a_robot_by_robot_reference(stations):
    """Battery.queue against a plain loop: per env and station, of the robots whose nearest station it is
    and that lie within charge_radius, the earliest arrival charges (ties by index); numpy and torch."""
    import torch

    env = gym.make_vec("ClarityPersistentTeam-v0", num_envs=2, n_robots=5, station=stations, charge_radius=0.3)
    battery = env.unwrapped.model.battery
    st = np.asarray(battery.stations)
    rng = np.random.default_rng(0)
    for _ in range(100):
        x = rng.uniform(0, 1, (20, 5, 2))
        x[rng.uniform(size=(20, 5)) < 0.5] *= 0.1
        arrival, step = rng.integers(-1, 5, (20, 5)), rng.integers(5, 9, 20)
        ref_c, ref_a = np.zeros((20, 5), bool), np.full((20, 5), -1)
        for b in range(20):
            d = np.hypot(*(st[None] - x[b][:, None]).transpose(2, 0, 1))  # (robots, stations)
            near, at = d.argmin(1), d.min(1) <= 0.3
            ref_a[b] = np.where(at, np.where(arrival[b] >= 0, arrival[b], step[b]), -1)
            for s in range(len(st)):
                here = [i for i in range(5) if at[i] and near[i] == s]
                if here:
                    ref_c[b, min(here, key=lambda i: (ref_a[b, i], i))] = True
        for xp_args in ((x, arrival, step), tuple(torch.as_tensor(a) for a in (x, arrival, step))):
            charging, waiting, arr = (np.asarray(v) for v in battery.queue(*xp_args))
            np.testing.assert_array_equal(charging, ref_c)
            np.testing.assert_array_equal(arr, ref_a)
            np.testing.assert_array_equal(waiting, (ref_a >= 0) & ~ref_c)
