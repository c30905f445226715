"""Robot teams with decay maps, fields and splits: one robot is ``ClarityCoverage-v0`` with the same field
(clarity, estimate, rmse, observations bitwise), fused measurements against the split filter, decay maps
against scalar runs, calibration of the team's estimate against ``1/q - 1``, the vector env against
single team envs, bad input."""

import copy

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import clarity_gym  # noqa: F401  (registers the ids)
from clarity_gym.clarity import clarity_step
from clarity_gym.envs.team import TeamConfig, TeamModel
from clarity_gym.envs.team.parallel import parallel_env
from clarity_gym.field.kalman import estimate_step, measure, split_parameters
from clarity_gym.grid import sensor_windows
from test_vector_env import assert_same, random_actions

TEAM = "ClarityCoverageTeam-v0"
SMALL = dict(grid_shape=(12, 12), horizon=2.0, terminate_at_target=False)


def _same_obs(team_obs, single_obs):
    for k in single_obs:
        np.testing.assert_array_equal(np.asarray(team_obs[k]).reshape(np.shape(single_obs[k])), single_obs[k], err_msg=k)
    assert set(team_obs) == set(single_obs)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"field": "brownian", "obs_keys": ("estimate", "decay")},
        {"field": "brownian", "Q": "hotspots", "start": "random", "target": "random", "obs_keys": ("decay", "estimate")},
        {"field": "stgp", "obs_type": "ego", "obs_keys": ("estimate",), "split": "val"},
        {"field": "brownian", "dynamics": "dubins", "heading": 0.4, "R": 0.1, "sensor": "gaussian"},
    ],
)
def test_one_robot_with_a_field_is_the_coverage_env_step_for_step(kwargs):
    """Clarity, truth, estimate, rmse, observations and rewards bitwise: the team draws the single task's
    reset and measurement noise in the same order."""
    kw = {**SMALL, "grid_shape": (16, 16), **kwargs}
    team = gym.make(TEAM, n_robots=1, **kw)
    single = gym.make("ClarityCoverage-v0", **kw)
    o1, i1 = team.reset(seed=4)
    o2, i2 = single.reset(seed=4)
    _same_obs(o1, o2)
    assert {k: i1[k] for k in i2} == i2 and "rmse" in i2
    rng = np.random.default_rng(0)
    for t in range(25):
        a = random_actions(rng, single.action_space.shape)
        o1, r1, te1, tr1, i1 = team.step(a[None])
        o2, r2, te2, tr2, i2 = single.step(a)
        _same_obs(o1, o2)
        assert (r1, te1, tr1) == (r2, te2, tr2)
        assert {k: i1[k] for k in i2} == i2, t
        if te2 or tr2:
            break
    s1, s2 = team.unwrapped.state, single.unwrapped.state
    for name in ("q", "m", "mu", "Q"):
        np.testing.assert_array_equal(getattr(s1, name), getattr(s2, name), err_msg=name)
    assert np.abs(s1.mu).max() > 0  # the estimate did move


def test_two_robots_on_one_spot_measure_like_one_robot_of_twice_the_rate():
    """Two coincident robots, ``C^2 / R`` each, are one measurement of rate ``2 C^2 / R``: the estimate is
    that of ``ClarityCoverage-v0`` with ``R / 2``, and one step is the split filter's update with the fused
    rate and the noise drawn from the team's generator (reconstructed here)."""
    kw = dict(SMALL, field="brownian", Q=0.2)
    team = gym.make(TEAM, n_robots=2, start=[(0.5, 0.5)] * 2, R=0.5, **kw)
    single = gym.make("ClarityCoverage-v0", start=(0.5, 0.5), R=0.25, **kw)
    team.reset(seed=1)
    single.reset(seed=1)
    rng = np.random.default_rng(2)
    for _ in range(15):
        a = random_actions(rng, (2,))
        _, r1, *_, i1 = team.step(np.stack([a, a]))
        _, r2, *_, i2 = single.step(a)
        assert r1 == r2 and i1["rmse"] == i2["rmse"]
    np.testing.assert_array_equal(team.unwrapped.state.mu, single.unwrapped.state.mu)

    model = TeamModel(TeamConfig(n_robots=2, start=[(0.43, 0.57)] * 2, R=0.5, **kw))
    s0 = model.reset(np.random.default_rng(0))
    s0.mu[...] = np.random.default_rng(5).normal(size=s0.mu.shape)  # an estimate away from the prior
    noise_rng = np.random.default_rng(9)
    replay = copy.deepcopy(noise_rng)
    s1, *_ = model.step(s0, np.zeros((1, 2, 2)), [noise_rng])
    sensor, dt = model.sensor, model.config.dt
    x = s0.x[0, :1]
    r, c, pts = sensor_windows(model.grid, sensor.reach, x[:, :2])
    win = (r[0][:, None], c[0][None, :])
    gamma = 2 * sensor.information_rate(x[:, None, None, :], pts)[0]
    a, g = split_parameters(gamma, 0.2, dt)
    noise = replay.standard_normal(gamma.size).reshape(gamma.shape)  # one normal per window cell, cell order
    z = measure(0.5 * (s0.m[0] + s1.m[0])[win], g, noise, 0.2 * dt / 4)  # the bridge mean; Q dt / 4 left to z
    expect = estimate_step(s0.mu[0][win], 1.0 / s0.q[0][win] - 1.0, z, a, g)
    np.testing.assert_array_equal(s1.mu[0][win], expect)
    outside = np.ones(model.grid.shape, bool)
    outside[win] = False
    np.testing.assert_array_equal(s1.mu[0][outside], s0.mu[0][outside])
    seen = gamma > 0
    assert seen.sum() >= 4 and not np.array_equal(s1.mu[0][win][seen], s0.mu[0][win][seen])
    np.testing.assert_array_equal(s1.q[0][win][seen], clarity_step(s0.q[0][win][seen], gamma[seen], 0.2, dt))


def _run_team(kwargs, steps=20, seed=3):
    env = gym.make(TEAM, **kwargs)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        obs, r, _, _, info = env.step(random_actions(rng, env.action_space.shape))
        out.append((env.unwrapped.state, r, info))
    return out


@pytest.mark.parametrize("team", [{"field": "brownian"}, {"sharing": "range", "comm_radius": 0.3}])
def test_a_constant_decay_map_equals_the_scalar_decay_bitwise(team):
    kw = dict(SMALL, n_robots=3, start="random", **team)
    grid = TeamConfig(**kw).grid
    a = _run_team({**kw, "Q": 0.3})
    b = _run_team({**kw, "Q": np.full(grid.shape, 0.3)})
    for (sa, ra, ia), (sb, rb, ib) in zip(a, b):
        np.testing.assert_array_equal(sa.q, sb.q)
        gains = [k for k in ia if k.startswith("sensing_gain_")]
        assert ra == rb and gains and all(ia[k] == ib[k] for k in gains)
        if sa.mu is not None:
            np.testing.assert_array_equal(sa.mu, sb.mu)
            np.testing.assert_array_equal(sa.m, sb.m)
            assert ia["rmse"] == ib["rmse"]


@pytest.mark.parametrize("team", [{"field": "brownian"}, {"sharing": "range", "comm_radius": 0.3}])
def test_a_two_valued_decay_map_equals_per_value_scalar_runs_region_by_region(team):
    kw = dict(SMALL, n_robots=3, start="random", **team)
    grid = TeamConfig(**kw).grid
    left = grid.centers()[..., 0] < 0.5
    runs = {k: _run_team({**kw, "Q": Q})[-1][0] for k, Q in (("map", np.where(left, 0.02, 0.7)), ("slow", 0.02), ("fast", 0.7))}
    names = ("q", "m", "mu") if "field" in team else ("q",)
    for name in names:
        got, slow, fast = (getattr(runs[k], name) for k in ("map", "slow", "fast"))
        np.testing.assert_array_equal(got[..., left], slow[..., left], err_msg=name)
        np.testing.assert_array_equal(got[..., ~left], fast[..., ~left], err_msg=name)
        assert not np.array_equal(slow, fast)
    if "field" not in team:
        assert runs["map"].q.shape[1] == 3  # every robot's own map, each decaying by the team's map


def test_sensing_gains_are_the_reward_beyond_the_decay_of_the_drawn_map():
    """The reward is the pure decay's deficit change (each cell by its own ``Q(p)``) plus the robots'
    sensing gains, measured against that same per-cell decay."""
    from clarity_gym.clarity import clarity_decay

    env = gym.make(TEAM, **SMALL, n_robots=3, Q="hotspots", Q_kwargs={"base": 0.2}, start="random")
    env.reset(seed=7)
    rng = np.random.default_rng(7)
    for _ in range(10):
        s = env.unwrapped.state
        decayed = clarity_decay(s.q, s.Q, env.unwrapped.config.dt)
        decay_part = (np.maximum(s.q_target - s.q, 0) - np.maximum(s.q_target - decayed, 0)).mean()
        _, r, *_, info = env.step(random_actions(rng, env.action_space.shape))
        gains = sum(v for k, v in info.items() if k.startswith("sensing_gain_"))
        assert gains > 0
        np.testing.assert_allclose(r, decay_part + gains, rtol=1e-9, atol=1e-15)


def test_hotspot_decay_is_drawn_per_episode_deterministic_and_observed_by_every_robot():
    kw = dict(SMALL, n_robots=3, Q="hotspots", obs_keys=("decay",), start="random", target="random")
    env = gym.make(TEAM, **kw)
    o1, _ = env.reset(seed=0)
    o2, _ = env.reset(seed=1)
    Q = env.unwrapped.state.Q[0]
    assert o1["decay"].shape == (144,) and o1["decay"].min() > 0
    assert not np.array_equal(o1["decay"], o2["decay"])
    np.testing.assert_array_equal(o2["decay"], Q.reshape(-1).astype(np.float32))
    np.testing.assert_array_equal(env.reset(seed=1)[0]["decay"], o2["decay"])
    # drawn from the row's generator after the target, as the single task: one robot draws its map
    single = gym.make("ClarityCoverage-v0", **{k: v for k, v in kw.items() if k != "n_robots"})
    single.reset(seed=1)
    one = gym.make(TEAM, **{**kw, "n_robots": 1})
    one.reset(seed=1)
    np.testing.assert_array_equal(one.unwrapped.state.Q, single.unwrapped.state.Q)
    # the robots' own observations (PettingZoo, dict and ego) carry the team's map
    for obs_type, key in (("dict", "decay"), ("ego", "global_decay")):
        pz = parallel_env(TEAM, **kw, obs_type=obs_type, sharing="range")
        obs, _ = pz.reset(seed=1)
        maps = [obs[a][key] for a in pz.agents]
        assert all(np.array_equal(m, maps[0]) for m in maps) and pz.observation_space(pz.agents[0])[key].contains(maps[0])
        if obs_type == "dict":
            np.testing.assert_array_equal(maps[0], o2["decay"])


@pytest.mark.parametrize("together", [False, True])
def test_team_estimate_is_calibrated_against_the_clarity(together):
    """A brownian truth follows the filter's model, so E[(m - mu)^2] = 1/q - 1 for the fused team filter,
    on seen and never-seen cells; ``together``: the robots of a team fly as one, so every seen cell has
    the fused rate of three robots (a filter counting fewer would be overconfident there)."""
    kw = dict(grid_shape=(10, 10), R=0.05, horizon=3.0, terminate_at_target=False, start="random", footprint_radius=0.15)
    grid = TeamConfig(**kw).grid
    Qv = 0.05 + 0.9 * (grid.centers()[..., 0] > 0.5)
    model = TeamModel(TeamConfig(**kw, n_robots=3, Q=Qv, field="brownian"))
    B = 200
    rngs = [np.random.default_rng(2000 + i) for i in range(B)]
    state = model.reset_many(rngs)
    if together:
        state.x[:, 1:] = state.x[:, :1]
    act = np.random.default_rng(0)
    for _ in range(30):
        a = act.uniform(-1, 1, (B, 3, 2))
        if together:
            a[:, 1:] = a[:, :1]
        state, *_ = model.step(state, a, rngs)
    P = 1.0 / state.q - 1.0
    ratio = (state.m - state.mu) ** 2 / P
    assert abs(ratio.mean() - 1.0) < 0.05
    never = 1.0 / clarity_step(0.1, 0.0, Qv, 3.0) - 1.0  # the variance of a never-measured cell
    seen = P < 0.9 * never
    assert 3000 < seen.sum() < seen.size - 3000
    assert abs(ratio[seen].mean() - 1.0) < 0.06
    assert abs(ratio[~seen].mean() - 1.0) < 0.06
    assert ((state.m - state.mu) ** 2)[seen].mean() < 0.2 * np.broadcast_to(never, P.shape)[seen].mean()


def test_split_draws_team_instances_from_disjoint_seed_ranges():
    kw = dict(SMALL, n_robots=2, target="random", start="random", Q="hotspots", obs_keys=("decay",), field="brownian")
    seen = {}
    for split in ("train", "test"):
        env = gym.make(TEAM, split=split, **kw)
        seen[split] = [env.reset(seed=s)[0]["decay"].tobytes() + env.unwrapped.state.m.tobytes() for s in range(4)]
    assert not set(seen["train"]) & set(seen["test"])
    env = gym.make(TEAM, split="test", **kw)
    assert [env.reset(seed=s)[0]["decay"].tobytes() + env.unwrapped.state.m.tobytes() for s in range(4)] == seen["test"]
    single = gym.make("ClarityCoverage-v0", split="test", **{k: v for k, v in kw.items() if k != "n_robots"})
    one = gym.make(TEAM, split="test", **{**kw, "n_robots": 1})
    o1, _ = one.reset(seed=2)
    o2, _ = single.reset(seed=2)
    _same_obs(o1, o2)
    np.testing.assert_array_equal(one.unwrapped.state.m, single.unwrapped.state.m)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_team_env_with_a_field_equals_single_team_envs(mode):
    shared = dict(grid_shape=(10, 10), horizon=0.9, n_robots=2, field="brownian", Q="hotspots", obs_keys=("estimate", "decay"))
    per_env = [{}, {"q0": 0.5, "start": "random"}, {"split": "test", "target": "random"}]
    vec = gym.make_vec(TEAM, num_envs=3, autoreset_mode=mode, env_configs=per_env, chunk_size=2, dtype="float64", **shared)
    ref = SyncVectorEnv([lambda c=c: gym.make(TEAM, **shared, **c) for c in per_env], autoreset_mode=mode)
    assert_same(vec.reset(seed=11), ref.reset(seed=11), "reset")
    rng = np.random.default_rng(11)
    ends = np.zeros(3, int)
    for t in range(25):
        a = random_actions(rng, vec.action_space.shape)
        out_v, out_r = vec.step(a), ref.step(a)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), out_v, out_r):
            assert_same(x, y, f"step {t} {name}")
        ends += out_r[2] | out_r[3]
    assert (ends >= 2).all()


def test_field_team_env_passes_the_checkers_and_the_robot_rows_see_the_estimate():
    from gymnasium.utils.env_checker import check_env

    kw = dict(SMALL, n_robots=2, field="brownian", obs_keys=("estimate",))
    for obs_type in ("dict", "ego"):
        check_env(gym.make(TEAM, obs_type=obs_type, **kw).unwrapped, skip_render_check=True)
    rows = gym.make_vec(TEAM, num_envs=4, robot_rows=True, dtype="float64", **kw)
    teams = gym.make_vec(TEAM, num_envs=2, dtype="float64", **kw)
    o_rows, _ = rows.reset(seed=0)
    o_team, _ = teams.reset(seed=0)
    a = np.random.default_rng(0).uniform(-1, 1, (4, 2))
    o_rows, *_ = rows.step(a)
    o_team, *_ = teams.step(a.reshape(2, 2, 2))
    est = o_rows["estimate"].reshape(2, 2, -1)
    np.testing.assert_array_equal(est[:, 0], o_team["estimate"])
    np.testing.assert_array_equal(est[:, 1], o_team["estimate"])
    assert np.abs(o_team["estimate"]).max() > 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"field": "brownian", "sharing": "range"}, "'field'"),
        ({"field": "brownian", "correlation": "gp"}, "'correlation'"),
        ({"correlation": "gp"}, "'correlation'"),
        ({"Q": np.zeros((3, 3))}, "'Q'"),
        ({"Q": "nope"}, "'Q'"),
        ({"obs_keys": ("estimate",)}, "'obs_keys'"),
        ({"field": "ocean"}, "'field'"),
        ({"split": "holdout"}, "'split'"),
    ],
)
def test_bad_team_field_input_is_refused_naming_it(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(TEAM, **kwargs)
    with pytest.raises(ValueError, match=match):
        TeamConfig(**kwargs)


def test_a_field_step_needs_the_noise_generators():
    model = TeamModel(TeamConfig(**SMALL, n_robots=2, field="brownian"))
    state = model.reset(np.random.default_rng(0))
    with pytest.raises(ValueError, match="rngs"):
        model.step(state, np.zeros((1, 2, 2)))
