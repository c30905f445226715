"""Robot teams on a shared clarity map: exact fusion, map sharing, one robot = ClarityCoverage-v0, the
vector envs (team rows and robot rows), the PettingZoo env, rendering and bad input."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import clarity_gym  # noqa: F401  (registers the ids)
from clarity_gym.envs.coverage import CoverageConfig, CoverageModel
from clarity_gym.envs.team import TeamConfig, TeamModel
from clarity_gym.envs.team.parallel import parallel_env
from test_vector_env import assert_same, random_actions

TEAM, DECAY = "ClarityCoverageTeam-v0", "ClarityCoverageTeamDecay-v0"


def test_defaults_are_the_fig2_map_with_four_spread_robots():
    env = gym.make(TEAM)
    obs, info = env.reset(seed=0)
    cfg = env.unwrapped.config
    assert cfg.n_robots == 4 and cfg.sharing == "global"
    np.testing.assert_allclose(obs["state"].reshape(4, 2), [[0.2, 0.2], [0.4, 0.2], [0.6, 0.2], [0.8, 0.2]], atol=1e-7)
    assert env.action_space == gym.spaces.Box(-1, 1, (4, 2), np.float32)
    assert obs["clarity"].shape == obs["target"].shape == (2500,)
    single = gym.make("ClarityCoverage-v0")
    _, info1 = single.reset(seed=0)
    assert info["mean_deficit"] == info1["mean_deficit"]
    decay = gym.make(DECAY).unwrapped.config
    assert (decay.grid_shape, decay.Q, decay.target, decay.start, decay.n_robots) == ((32, 32), 0.15, "random", "random", 4)


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"sharing": "range"}, {"obs_type": "ego"}, {"dynamics": "dubins"}, {"max_speed": (0.5, 0.2), "R": (0.5, 1.0), "n_robots": 2}],
)
def test_env_checkers_are_clean(kwargs):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(TEAM, horizon=2.0, **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
        sb3_check_env(env, warn=True)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"start": "random", "target": "random"},
        {"dynamics": "dubins", "heading": 0.7},
        {"obs_type": "ego", "start": "random"},
        {"target": "random", "grid_shape": (20, 30), "team": {"sharing": "range"}},
    ],
)
def test_one_robot_is_the_coverage_env_step_for_step(kwargs):
    kwargs = dict(kwargs)
    team = gym.make(TEAM, n_robots=1, **kwargs.pop("team", {}), **kwargs)
    single = gym.make("ClarityCoverage-v0", **kwargs)
    o1, i1 = team.reset(seed=5)
    o2, i2 = single.reset(seed=5)
    rng = np.random.default_rng(0)

    def same(a, b):
        for k in b:
            np.testing.assert_array_equal(np.asarray(a[k]).reshape(np.shape(b[k])), b[k], err_msg=k)

    same(o1, o2)
    for t in range(80):
        a = random_actions(rng, single.action_space.shape)
        o1, r1, te1, tr1, i1 = team.step(a[None])
        o2, r2, te2, tr2, i2 = single.step(a)
        same(o1, o2)
        assert (r1, te1, tr1) == (r2, te2, tr2)
        assert {k: i1[k] for k in i2} == i2
        np.testing.assert_array_equal(team.unwrapped.state.x, single.unwrapped.state.x)  # one layout: (B, N, n)


def test_two_robots_on_one_spot_are_one_robot_at_twice_the_rate():
    """Exact fusion: two robots at the same place add their rates, ``2 C^2 / R = C^2 / (R / 2)``."""
    start = [(0.5, 0.5), (0.5, 0.5)]
    for R in (0.5, 0.3):
        team = gym.make(TEAM, n_robots=2, start=start, R=R, Q=0.01)
        single = gym.make("ClarityCoverage-v0", start=(0.5, 0.5), R=R / 2, Q=0.01)
        team.reset(seed=0)
        single.reset(seed=0)
        rng = np.random.default_rng(1)
        for _ in range(60):
            a = rng.uniform(-1, 1, 2)
            o1, r1, *_ = team.step(np.stack([a, a]))
            o2, r2, *_ = single.step(a)
            np.testing.assert_array_equal(o1["clarity"], o2["clarity"])
            assert r1 == r2


def test_two_distinct_robots_add_their_rates_where_footprints_overlap():
    """Rates add cell by cell: two overlapping robots raise a cell they both see more than either alone."""
    model = TeamModel(TeamConfig(n_robots=2, start=[(0.5, 0.5), (0.56, 0.5)]))
    st = model.reset(np.random.default_rng(0))
    st, *_ = model.step(st, np.zeros((1, 2, 2)))
    alone = CoverageModel(CoverageConfig(start=(0.5, 0.5)))
    sa = alone.reset(np.random.default_rng(0))
    sa, *_ = alone.step(sa, np.zeros((1, 2)))
    ix, iy = model.grid.cell_of((0.53, 0.5))
    assert st.q[0, ix, iy] > sa.q[0, ix, iy] > 0.1
    from clarity_gym.clarity import clarity_step

    assert st.q[0, ix, iy] == clarity_step(0.1, 2 * (1.0 / 0.5), 0.001, 0.1)


def _spread_out(env, steps, rng):
    """Robots 0 and 1 of a two-robot team hover near their own corners (out of each other's range)."""
    for _ in range(steps):
        yield np.clip(rng.normal(0, 0.3, (2, 2)), -1, 1)


def test_range_sharing_out_of_range_maps_evolve_independently():
    starts = [(0.15, 0.15), (0.85, 0.85)]
    team = gym.make(TEAM, n_robots=2, start=starts, sharing="range", comm_radius=0.2, target="random")
    singles = [gym.make("ClarityCoverage-v0", start=s, target="random") for s in starts]
    obs, _ = team.reset(seed=3)
    for s in singles:
        s.reset(seed=3)
    rng = np.random.default_rng(0)
    for a in _spread_out(team, 60, rng):
        obs, *_ = team.step(a)
        maps = obs["clarity"].reshape(2, -1)
        for i, s in enumerate(singles):
            o, *_ = s.step(a[i])
            np.testing.assert_array_equal(maps[i], o["clarity"])
    x = team.unwrapped.state.x[0]
    assert np.hypot(*(x[0, :2] - x[1, :2])) > 0.2  # they stayed apart


def test_range_sharing_connected_is_global_and_never_exceeds_it():
    kw = dict(n_robots=3, start="random", target="random", Q=0.05)
    glob = gym.make(TEAM, **kw)
    always = gym.make(TEAM, sharing="range", comm_radius=float("inf"), **kw)
    short = gym.make(TEAM, sharing="range", comm_radius=0.25, **kw)
    for e in (glob, always, short):
        e.reset(seed=8)
    rng = np.random.default_rng(2)
    for _ in range(150):
        a = rng.uniform(-1, 1, (3, 2))
        og, rg, *_ = glob.step(a)
        oa, ra, *_ = always.step(a)
        os_, *_ = short.step(a)
        for m in oa["clarity"].reshape(3, -1):
            np.testing.assert_array_equal(m, og["clarity"])  # connected: every map is the global map
        assert ra == rg
        maps = os_["clarity"].reshape(3, -1)
        assert np.all(maps <= og["clarity"])  # the max merge never over-counts information
    links = short.unwrapped.model.links(short.unwrapped.state.x)
    assert links.shape == (1, 3, 3) and np.all(links[0].diagonal())


def test_range_merge_takes_the_cellwise_maximum_of_a_group():
    model = TeamModel(TeamConfig(n_robots=3, sharing="range", comm_radius=0.15, start=[(0.1, 0.1), (0.2, 0.1), (0.9, 0.9)], Q=0.0))
    st = model.reset(np.random.default_rng(0))
    rng = np.random.default_rng(0)
    st.q[0] = rng.uniform(0, 1, st.q[0].shape)
    before = st.q[0].copy()
    far = model.grid.cell_of((0.5, 0.5))  # no robot sees this cell
    st2, *_ = model.step(st, np.zeros((1, 3, 2)))
    q = st2.q[0][:, far[0], far[1]]
    linked = max(before[0][tuple(far)], before[1][tuple(far)])
    assert q[0] == q[1] == linked and q[2] == before[2][tuple(far)]


def test_sensing_gains_add_up_to_the_reward_beyond_decay():
    env = gym.make(TEAM, Q=0.0)  # without decay the robots' gains are the whole reward
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        _, r, _, _, info = env.step(rng.uniform(-1, 1, (4, 2)))
        gains = {k: v for k, v in info.items() if k.startswith("sensing_gain")}
        assert set(gains) == {f"sensing_gain_robot_{i}" for i in range(4)}
        assert sum(gains.values()) == pytest.approx(r, rel=1e-9, abs=1e-15)
        assert all(g >= 0 for g in gains.values())


def test_heterogeneous_robots_move_and_sense_by_their_own_settings():
    env = gym.make(TEAM, n_robots=2, max_speed=(0.5, 0.2), footprint_radius=(0.05, 0.15), start=[(0.3, 0.5), (0.7, 0.5)])
    env.reset(seed=0)
    obs, *_ = env.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
    np.testing.assert_allclose(obs["state"].reshape(2, 2), [[0.35, 0.5], [0.72, 0.5]], atol=1e-6)
    q = obs["clarity"].reshape(50, 50)
    seen = q > 0.1 + 1e-9
    xs = np.nonzero(seen.any(1))[0]
    left, right = xs[xs < 25], xs[xs >= 25]
    assert len(right) > 2 * len(left)  # the wider footprint covers more cells


def test_collisions_count_and_end_the_episode_when_asked():
    kw = dict(n_robots=2, start=[(0.5, 0.5), (0.53, 0.5)], min_separation=0.05)
    env = gym.make(TEAM, **kw)
    env.reset(seed=0)
    _, _, term, _, info = env.step(np.zeros((2, 2)))
    assert term and info["collisions"] == 1 and info["collisions_total"] == 1
    env = gym.make(TEAM, terminate_on_collision=False, **kw)
    env.reset(seed=0)
    for k in range(1, 4):
        _, _, term, _, info = env.step(np.zeros((2, 2)))
        assert not term and info["collisions_total"] == k
    for _ in range(3):
        _, _, _, _, info = env.step(np.array([[-1.0, 0.0], [1.0, 0.0]]))
    assert info["collisions"] == 0 and info["collisions_total"] == 3


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"n_robots": 0}, "n_robots"),
        ({"n_robots": 2.5}, "n_robots"),
        ({"max_speed": (0.5, 0.5)}, "max_speed"),
        ({"footprint_radius": [0.1] * 5}, "footprint_radius"),
        ({"R": (0.5, 0.5, 0.5, -1.0)}, "'R'"),
        ({"comm_radius": -0.1}, "comm_radius"),
        ({"start": [(0.1, 0.1)] * 3}, "start"),
        ({"start": [(0.1, 0.1)] * 3 + [(2.0, 0.1)]}, "start"),
        ({"sharing": "local"}, "sharing"),
        ({"min_separation": -1.0}, "min_separation"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_config_raises_naming_the_key(kwargs, key):
    with pytest.raises(ValueError, match=key):
        gym.make(TEAM, **kwargs)


def test_a_joint_action_of_the_wrong_shape_raises():
    env = gym.make(TEAM)
    env.reset(seed=0)
    for bad in (np.zeros(2), np.zeros((3, 2)), np.zeros((4, 3))):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    vec = gym.make_vec(TEAM, num_envs=2)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.zeros((2, 3, 2)))
    env.step(np.zeros((4, 2)))


def test_reset_options_change_the_team_but_not_its_spaces():
    env = gym.make(TEAM).unwrapped
    env.reset(seed=0, options={"max_speed": 0.25, "start": "random"})
    assert env.config.max_speed == 0.25
    with pytest.raises(ValueError, match="n_robots"):
        env.reset(options={"n_robots": 3})


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(
    "kwargs",
    [{"sharing": "range", "comm_radius": 0.3, "start": "random", "target": "random"}, {"obs_type": "ego", "n_robots": 3}],
)
def test_vector_env_is_bitwise_n_single_envs(kwargs, mode):
    shared = {"horizon": 0.8, **kwargs}
    per_env = [{}, {"q0": 0.3}, {"target": "uniform", "target_kwargs": {"level": 0.05}}]
    vec = gym.make_vec(TEAM, num_envs=3, dtype="float64", autoreset_mode=mode, env_configs=per_env, chunk_size=2, **shared)
    ref = SyncVectorEnv([lambda c=c: gym.make(TEAM, **{**shared, **c}) for c in per_env], autoreset_mode=mode)
    assert_same(vec.reset(seed=4), ref.reset(seed=4), "reset")
    rng = np.random.default_rng(0)
    ends = 0
    for t in range(30):
        a = random_actions(rng, vec.action_space.shape)
        out_v, out_r = vec.step(a), ref.step(a)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), out_v, out_r):
            assert_same(x, y, f"step {t} {name}")
        ends += int(np.sum(out_r[2] | out_r[3]))
    assert ends >= 6


def test_float32_vector_env_agrees_with_single_envs_to_rounding():
    vec = gym.make_vec(DECAY, num_envs=2)
    singles = [gym.make(DECAY) for _ in range(2)]
    o, _ = vec.reset(seed=1)
    for i, s in enumerate(singles):
        s.reset(seed=1 + i)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1, 1, (2, 4, 2))
        o, r, *_ = vec.step(a)
        for i, s in enumerate(singles):
            oi, ri, *_ = s.step(a[i])
            np.testing.assert_allclose(o["clarity"][i], oi["clarity"], atol=1e-6)
            assert r[i] == pytest.approx(ri, abs=1e-6)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_robot_rows_are_the_robots_own_observations(mode):
    kw = dict(obs_type="ego", n_robots=3, horizon=0.5)
    rows = gym.make_vec(DECAY, num_envs=6, robot_rows=True, autoreset_mode=mode, dtype="float64", **kw)
    assert rows.num_envs == 6 and rows.single_action_space.shape == (2,)
    singles = [gym.make(DECAY, **kw) for _ in range(2)]
    obs, _ = rows.reset(seed=10)
    for t, s in enumerate(singles):
        s.reset(seed=10 + t)
    rng = np.random.default_rng(0)

    def check(batch, t, per):
        for k in per:
            np.testing.assert_allclose(batch[k][3 * t : 3 * t + 3], per[k], atol=1e-6, err_msg=k)

    for step in range(5):  # the episodes end at the fifth step
        for t, s in enumerate(singles):
            check(obs, t, s.unwrapped.observe_robots())
        a = rng.uniform(-1, 1, (6, 2))
        obs, r, term, trunc, info = rows.step(a)
        for t, s in enumerate(singles):
            _, rt, te, tr, it = s.step(a[3 * t : 3 * t + 3])
            np.testing.assert_array_equal(r[3 * t : 3 * t + 3], rt)
            assert list(trunc[3 * t : 3 * t + 3]) == [tr] * 3
            gains = [it[f"sensing_gain_robot_{i}"] for i in range(3)]
            step_info = info["final_info"] if "final_info" in info else info  # SAME_STEP: the ending step's
            np.testing.assert_array_equal(step_info["sensing_gain"][3 * t : 3 * t + 3], gains)
    assert trunc.all()
    for t, s in enumerate(singles):
        if mode == AutoresetMode.SAME_STEP:
            final = {k: np.stack([info["final_obs"][3 * t + i][k] for i in range(3)]) for k in obs}
            check(final, 0, s.unwrapped.observe_robots())
        else:
            check(obs, t, s.unwrapped.observe_robots())
    with pytest.raises(ValueError, match="multiple of n_robots"):
        gym.make_vec(DECAY, num_envs=5, robot_rows=True)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_own_row_rewards_split_the_team_reward_by_sensing_gain(mode):
    kw = dict(n_robots=3, horizon=0.5, autoreset_mode=mode, dtype="float64")
    own = gym.make_vec(TEAM, num_envs=6, robot_rows=True, row_reward="own", **kw)
    team = gym.make_vec(TEAM, num_envs=6, robot_rows=True, **kw)
    own.reset(seed=0)
    team.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(8):
        a = rng.uniform(-1, 1, (6, 2))
        _, ro, *_, info = own.step(a)
        _, rt, *_ = team.step(a)
        np.testing.assert_allclose(ro.reshape(2, 3).sum(1), rt.reshape(2, 3)[:, 0], rtol=1e-12, atol=1e-15)
        step = info["final_info"] if "final_info" in info else info
        gains = step["sensing_gain"].reshape(2, 3)
        np.testing.assert_allclose(np.diff(ro.reshape(2, 3), axis=1), np.diff(gains, axis=1), atol=1e-15)
    with pytest.raises(ValueError, match="row_reward"):
        gym.make_vec(TEAM, num_envs=4, robot_rows=True, row_reward="mine")
    with pytest.raises(ValueError, match="row_reward"):
        gym.make_vec(TEAM, num_envs=4, row_reward="own")


def test_sb3_ppo_trains_one_policy_shared_by_the_robots():
    from stable_baselines3 import PPO

    from clarity_gym.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env(DECAY, num_envs=8, robot_rows=True, obs_type="ego", horizon=1.0)
    model = PPO("MultiInputPolicy", venv, n_steps=16, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    assert model.num_timesteps == 256
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (8, 2)


@pytest.mark.parametrize("kwargs", [{}, {"env_id": DECAY, "obs_type": "ego"}, {"sharing": "range", "n_robots": 3}])
def test_pettingzoo_parallel_api_and_seed_tests_pass(kwargs):
    from pettingzoo.test import parallel_api_test, parallel_seed_test

    kwargs = {"horizon": 1.5, **kwargs}
    env = parallel_env(**kwargs)
    with pytest.warns(UserWarning, match="not config keys"):  # the API test resets with options={"options": 1}
        parallel_api_test(env, num_cycles=40)
    parallel_seed_test(lambda: parallel_env(**kwargs), num_cycles=40)


def test_pettingzoo_env_is_the_gymnasium_env_robot_by_robot():
    pz = parallel_env(DECAY, obs_type="ego")
    team = gym.make(DECAY, obs_type="ego")
    obs, infos = pz.reset(seed=2)
    joint, _ = team.reset(seed=2)
    assert pz.agents == ["robot_0", "robot_1", "robot_2", "robot_3"]
    assert pz.observation_space("robot_1") is pz.observation_space("robot_1")
    rng = np.random.default_rng(0)
    while pz.agents:
        a = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
        obs, rew, term, trunc, infos = pz.step({f"robot_{i}": a[i] for i in range(4)})
        joint, r, te, tr, info = team.step(a)
        for i in range(4):
            for k, v in obs[f"robot_{i}"].items():
                np.testing.assert_array_equal(v, joint[k].reshape(4, -1)[i])
            assert rew[f"robot_{i}"] == r and term[f"robot_{i}"] == te and trunc[f"robot_{i}"] == tr
            assert infos[f"robot_{i}"]["sensing_gain"] == info[f"sensing_gain_robot_{i}"]
    assert pz.state().shape == pz.state_space.shape
    with pytest.raises(RuntimeError):
        pz.step({})
    pz.reset(seed=0)
    with pytest.raises(ValueError, match="robot_3"):
        pz.step({f"robot_{i}": np.zeros(2) for i in range(3)})
    with pytest.raises(ValueError, match="robot_0"):
        pz.step({**{f"robot_{i}": np.zeros(2) for i in range(4)}, "robot_0": np.zeros(3)})


def test_frames_draw_every_robot_in_its_own_colour():
    from clarity_gym.envs.team.viewer import ROBOT_COLOURS

    env = gym.make(TEAM, render_mode="rgb_array", render_size=160)
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.tile([0.0, 1.0], (4, 1)))
    frame = env.render()
    assert frame.shape == (160, 160, 3) and frame.dtype == np.uint8
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    assert all(c in colours for c in ROBOT_COLOURS[:4])
    vec = gym.make_vec(TEAM, num_envs=2, render_mode="rgb_array", render_size=160)
    vec.reset(seed=0)
    for _ in range(20):
        vec.step(np.tile([0.0, 1.0], (2, 4, 1)))
    np.testing.assert_array_equal(vec.render()[0], frame)
