"""Flat observations (``obs_type="flat"`` / ``"ego_flat"``) and flat infos on every id: the flat observation
is the dict observation's content in the documented layout; no info value is a dict, and reset and step
infos have the same keys; the checkers and TorchRL take every id."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

import clarity_gym
from clarity_gym.envs.flat import flatten, unflatten
from clarity_gym.envs.team.parallel import parallel_env

IDS = list(clarity_gym.ENV_SPECS)
COVERAGE = [i for i in IDS if "Coverage" in i or "Field" in i]
TEAMS = [i for i in IDS if "Team" in i]
#: Small settings per id, so that full episodes and the checkers stay quick.
SMALL = {i: {"grid_shape": (12, 10)} for i in COVERAGE}
SMALL["ClarityFieldDecay-v0"] = {"grid_shape": (12, 10), "horizon": 2.0}


def _steps(env, n, seed=0, vector=False):
    """Reset and ``n`` seeded random steps: the observations, rewards and infos (reset's first)."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, info)]
    space = env.action_space
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(space.low, space.high).astype(np.float32))
        out.append((obs, r, info))
        if not vector and (term or trunc):
            obs, info = env.reset()
            out.append((obs, 0.0, info))
    return out


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("vector", [False, True])
def test_flat_observation_is_the_dict_content_in_its_layout(env_id, vector):
    kw = SMALL.get(env_id, {})

    def make(obs_type):
        if vector:
            return gym.make_vec(env_id, 2, obs_type=obs_type, **kw)
        return gym.make(env_id, obs_type=obs_type, **kw)

    d, f = make("dict"), make("flat")
    model = f.unwrapped.model if not vector else f.model
    layout = model.flat_layout()
    space = f.single_observation_space if vector else f.observation_space
    dspace = d.single_observation_space if vector else d.observation_space
    assert isinstance(space, spaces.Box) and space.dtype == np.float32
    assert [k for k, _ in layout] == [k for k, _ in layout if k in dspace.spaces] and {k for k, _ in layout} == set(dspace.spaces)
    assert layout[-1][1].stop == space.shape[0] and layout[0][0] == "state"
    for k, sl in layout:  # the bounds are the dict's
        np.testing.assert_array_equal(space.low[sl], dspace[k].low.ravel())
        np.testing.assert_array_equal(space.high[sl], dspace[k].high.ravel())
    for (od, rd, _), (of, rf, _) in zip(_steps(d, 30, vector=vector), _steps(f, 30, vector=vector)):
        assert (f.observation_space if vector else space).contains(of)
        np.testing.assert_array_equal(of, flatten(od, layout))
        back = unflatten(of, layout)
        for k in od:
            np.testing.assert_array_equal(back[k], od[k])
        np.testing.assert_array_equal(rd, rf)


@pytest.mark.parametrize("env_id", COVERAGE)
def test_ego_flat_is_the_ego_content(env_id):
    kw = SMALL[env_id]
    e, f = gym.make(env_id, obs_type="ego", **kw), gym.make(env_id, obs_type="ego_flat", **kw)
    layout = f.unwrapped.model.flat_layout()
    assert layout == e.unwrapped.model.flat_layout()  # an ego env's flat layout is ego_flat's
    assert [k for k, _ in layout][:4] == ["position", "local_deficit", "global_deficit", "global_target"]
    for (oe, re, _), (of, rf, _) in zip(_steps(e, 20), _steps(f, 20)):
        assert f.observation_space.contains(of)
        np.testing.assert_array_equal(of, flatten(oe, layout))
        assert re == rf


def test_landing_flat_layout_is_unchanged():
    """The landing task's flat observation (older than the shared one): the same 8 numbers and bounds."""
    env = gym.make("ClarityLanding-v0", obs_type="flat")
    m = env.unwrapped.model
    lim = m.config.x_limit
    np.testing.assert_array_equal(env.observation_space.low, np.append(m._obs_low, [-lim, 0.0]).astype(np.float32))
    np.testing.assert_array_equal(env.observation_space.high, np.append(m._obs_high, [lim, 1.0]).astype(np.float32))
    assert [(k, (s.start, s.stop)) for k, s in m.flat_layout()] == [("state", (0, 6)), ("site_estimate", (6, 7)), ("clarity", (7, 8))]
    obs, _ = env.reset(seed=0)
    st = env.unwrapped.state
    np.testing.assert_array_equal(obs, np.concatenate([m.clipped_state(st), m.clipped_estimate(st), st.q.astype(np.float32)[:, None]], 1)[0])


@pytest.mark.parametrize("env_id", IDS)
def test_checkers_take_every_flat_env(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    kw = SMALL.get(env_id, {})
    for obs_type in ("flat", "ego_flat") if env_id in COVERAGE else ("flat",):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(gym.make(env_id, obs_type=obs_type, **kw).unwrapped, skip_render_check=True)
            sb3_check_env(gym.make(env_id, obs_type=obs_type, **kw), warn=True)


@pytest.mark.parametrize("obs_type", ["flat", "ego_flat"])
def test_team_per_robot_flat_views(obs_type):
    from pettingzoo.test import parallel_api_test

    base = "dict" if obs_type == "flat" else "ego"
    kw = {"grid_shape": (12, 10), "n_robots": 3}
    with pytest.warns(UserWarning, match="not config keys"):  # the API test resets with options={"options": 1}
        parallel_api_test(parallel_env("ClarityCoverageTeam-v0", obs_type=obs_type, **kw), num_cycles=30)
    pz, ref = parallel_env("ClarityCoverageTeam-v0", obs_type=obs_type, **kw), parallel_env("ClarityCoverageTeam-v0", obs_type=base, **kw)
    layout = pz.env.model.robot_flat_layout()
    assert layout == ref.env.model.robot_flat_layout() and layout[-1][0] == ("target" if base == "dict" else "others")
    if base == "dict":
        assert [k for k, _ in layout] == ["state", "others", "clarity", "target"]
    obs, _ = pz.reset(seed=1)
    robs, _ = ref.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(10):
        for a in pz.agents:
            assert isinstance(pz.observation_space(a), spaces.Box) and pz.observation_space(a).contains(obs[a])
            np.testing.assert_array_equal(obs[a], flatten(robs[a], layout))
        acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in pz.agents}
        obs, rew, _, _, infos = pz.step(acts)
        robs, rrew, _, _, rinfos = ref.step(acts)
        assert rew == rrew and infos == rinfos
    # the robot rows: the same flat views, one row per robot
    rows = gym.make_vec("ClarityCoverageTeam-v0", 6, robot_rows=True, obs_type=obs_type, **kw)
    ref_rows = gym.make_vec("ClarityCoverageTeam-v0", 6, robot_rows=True, obs_type=base, **kw)
    assert rows.single_observation_space == pz.observation_space("robot_0")
    for (o, r, i), (ro, rr, ri) in zip(_steps(rows, 12, vector=True), _steps(ref_rows, 12, vector=True)):
        np.testing.assert_array_equal(o, flatten(ro, layout))
        np.testing.assert_array_equal(r, rr)
        np.testing.assert_array_equal(i["sensing_gain"], ri["sensing_gain"])


@pytest.mark.parametrize("obs_type", ["flat", "ego_flat"])
def test_supersuit_takes_the_flat_team_env(obs_type):
    ss = pytest.importorskip("supersuit")
    kw = {"obs_type": obs_type, "grid_shape": (12, 10)}
    env = ss.flatten_v0(ss.pad_observations_v0(parallel_env("ClarityCoverageTeam-v0", **kw)))
    obs, _ = env.reset(seed=0)
    assert all(o.ndim == 1 for o in obs.values())
    obs, rewards, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    assert set(obs) == set(rewards) == set(env.agents) and len(set(rewards.values())) == 1  # cooperative
    vec = ss.pettingzoo_env_to_vec_env_v1(parallel_env("ClarityCoverageTeam-v0", **kw))  # one row per robot
    rows, _ = vec.reset(seed=0)
    assert rows.shape == (4, *parallel_env("ClarityCoverageTeam-v0", **kw).observation_space("robot_0").shape)
    rows, r, *_ = vec.step(np.zeros((4, 2), np.float32))
    assert rows.shape[0] == 4 and np.all(r == r[0])


@pytest.mark.parametrize("env_id", ["ClarityCoverage-v0", "ClarityCoverageTeam-v0"])
@pytest.mark.parametrize("obs_type", ["flat", "ego_flat"])
def test_flat_on_torch_equals_numpy(env_id, obs_type):
    torch = pytest.importorskip("torch")
    kw = {"grid_shape": (12, 10), "obs_type": obs_type, "dtype": "float64"}
    t, n = gym.make_vec(env_id, 3, device="cpu", **kw), gym.make_vec(env_id, 3, **kw)
    ot, _ = t.reset(seed=0)
    on, _ = n.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        assert isinstance(ot, torch.Tensor) and ot.dtype == torch.float32 and tuple(ot.shape) == on.shape
        np.testing.assert_allclose(ot.numpy(), on, atol=1e-6)
        a = rng.uniform(-1, 1, n.action_space.shape).astype(np.float32)
        ot, *_ = t.step(torch.as_tensor(a))
        on, *_ = n.step(a)


# ----------------------------------------------------------------------------- flat infos
def _no_dicts(info, where):
    nested = [k for k, v in info.items() if isinstance(v, dict)]
    assert not nested, f"{where}: info values {nested} are dicts"


@pytest.mark.parametrize("env_id", IDS)
def test_infos_are_flat_with_the_same_keys_at_reset_and_step(env_id):
    kw = SMALL.get(env_id, {})
    env = gym.make(env_id, **kw)
    infos = [i for _, _, i in _steps(env, 40)]
    for info in infos:
        _no_dicts(info, env_id)
        assert set(info) == set(infos[0]), f"{env_id}: keys {sorted(set(info) ^ set(infos[0]))} differ between infos"
        assert all(isinstance(v, (bool, float)) for v in info.values())
    assert any(k.startswith("reward_") for k in infos[0])
    venv = gym.make_vec(env_id, 2, **kw)
    vinfos = [i for _, _, i in _steps(venv, 40, vector=True)]
    for info in vinfos:
        _no_dicts(info, f"{env_id} vector")
        assert set(info) == set(vinfos[0])
        assert set(k for k in info if not k.startswith("_")) == set(infos[0])
    sinfos = [i for _, _, i in _steps(gym.make_vec(env_id, 2, autoreset_mode=AutoresetMode.SAME_STEP, **kw), 40, vector=True)]
    for info in sinfos:  # SAME_STEP: Gymnasium's final_info (a dict by its convention) holds the ending step's
        _no_dicts({k: v for k, v in info.items() if k != "final_info"}, f"{env_id} same-step")
        if "final_info" in info:
            _no_dicts(info["final_info"], f"{env_id} final_info")
            assert set(info["final_info"]) == set(vinfos[0])


def test_team_infos_name_every_robot_gain():
    env = gym.make("ClarityCoverageTeam-v0", Q=0.0, grid_shape=(12, 10))
    _, info = env.reset(seed=0)
    names = [f"sensing_gain_robot_{i}" for i in range(4)]
    assert all(info[k] == 0.0 for k in names) and info["reward_deficit_decrease"] == 0.0
    _, r, _, _, info = env.step(np.full((4, 2), 0.5, np.float32))
    assert sum(info[k] for k in names) == pytest.approx(r, rel=1e-9) and info["reward_deficit_decrease"] == r
    pz = parallel_env("ClarityCoverageTeam-v0", grid_shape=(12, 10))
    _, infos = pz.reset(seed=0)
    assert all(set(i) == set(infos["robot_0"]) and "sensing_gain" in i and not any(k in i for k in names) for i in infos.values())


# ----------------------------------------------------------------------------- TorchRL
@pytest.mark.parametrize("env_id", IDS)
def test_torchrl_steps_every_id(env_id):
    pytest.importorskip("torchrl")
    from torchrl.envs import GymEnv, GymWrapper

    for make in (  # "module:id": TorchRL's worker processes import the package that registers the id
        lambda: GymEnv(f"clarity_gym:{env_id}", num_envs=2),
        lambda: GymWrapper(gym.make_vec(env_id, 2, autoreset_mode=AutoresetMode.SAME_STEP)),
    ):
        env = make()
        try:
            env.set_seed(0)
            td = env.rollout(3, break_when_any_done=False)
            assert tuple(td.batch_size) == (2, 3)
            assert any(k.startswith("reward_") for k in td["next"].keys())
            assert td["next", "reward"].isfinite().all()
        finally:
            env.close()
