"""Every registered id has a native vector env (``gym.make_vec``) equal to N single envs in a
``SyncVectorEnv`` (bitwise in float64, across autoresets of both modes), which SB3 trains on."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import batch_space

import clarity_gym
from clarity_gym.envs.vector import ModelVectorEnv
from test_vector_env import assert_same, random_actions

#: Per id: shared config (short episodes) and per-env reset-time configs, so that the envs end their
#: episodes at different steps and draw from their own generators.
CASES = {
    "ClarityCoverage-v0": (
        {"horizon": 1.2},
        [{"target": "uniform", "target_kwargs": {"level": 0.09}}, {"start": "random", "target": "random"}, {}],
    ),
    "ClarityCoverageDecay-v0": ({"horizon": 0.9}, [{}, {"q0": 0.5}, {"start": (0.1, 0.9)}]),
    "ClarityPersistent-v0": ({"horizon": 0.9}, [{}, {"q0": 0.5}, {"start": (0.1, 0.9)}]),
    "ClarityPersistentTeam-v0": ({"horizon": 0.9, "grid_shape": (12, 12)},
                                 [{}, {"q0": 0.5}, {"start": ((0.1, 0.9), (0.0, 0.0), (0.0, 0.01))}]),
    "ClarityFieldDecay-v0": (
        {"horizon": 0.9, "grid_shape": (12, 12)},
        [{}, {"q0": 0.5}, {"split": "test", "start": (0.1, 0.9), "target_kwargs": {"level": 0.3}}],
    ),
    "ClarityCoverageTeam-v0": (
        {"horizon": 1.2},
        [{"target": "uniform", "target_kwargs": {"level": 0.09}}, {"start": "random", "target": "random"}, {}],
    ),
    "ClarityCoverageTeamDecay-v0": ({"horizon": 0.9}, [{}, {"q0": 0.5}, {"start": ((0.1, 0.9),) * 4}]),
    "ClarityLanding-v0": (
        {"horizon": 0.25, "dt": 0.01},
        [{"site": "random"}, {"start": (0.0, 0.3), "start_velocity": (0.0, -3.0)}, {"start": (9.9, 5.0), "start_velocity": (5.0, 0.0)}],
    ),
    "ClarityPerceive-v0": ({"horizon": 0.6}, [{"start": "random"}, {}, {"q0": 0.4, "start": (0.0, 2.0)}]),
    "ClarityPerceiveDubins-v0": ({"horizon": 0.45}, [{"start": "random", "heading": 1.0}, {}, {"q0": 0.2}]),
    "ClarityPerceiveRandom-v0": ({"horizon": 0.6}, [{}, {"split": "test"}, {"q0": 0.4, "start": (0.0, 2.0), "split": None}]),
    "ClarityPerceiveDubinsRandom-v0": ({"horizon": 0.45}, [{}, {"split": "val", "q0_range": (0.2, 0.3)}, {"heading": 1.0}]),
}


def test_every_id_has_a_case_and_a_native_vector_env():
    assert set(CASES) == set(clarity_gym.ENV_IDS)
    for env_id in clarity_gym.ENV_IDS:
        vec = gym.make_vec(env_id, num_envs=2)
        assert isinstance(vec.unwrapped, ModelVectorEnv), env_id
        single = gym.make(env_id)
        assert vec.single_observation_space == single.observation_space
        assert vec.single_action_space == single.action_space
        assert vec.observation_space == batch_space(single.observation_space, 2)
        vec.close()


def _parity(env_id, mode, steps=60, seed=11):
    shared, per_env = CASES[env_id]
    kw = {"dtype": "float64"} if env_id.startswith(("ClarityCoverage", "ClarityField", "ClarityPersistent")) else {}
    vec = gym.make_vec(env_id, num_envs=len(per_env), autoreset_mode=mode, env_configs=per_env, chunk_size=2, **kw, **shared)
    ref = SyncVectorEnv([lambda c=c: gym.make(env_id, **shared, **c) for c in per_env], autoreset_mode=mode)
    obs_v, info_v = vec.reset(seed=seed)
    obs_r, info_r = ref.reset(seed=seed)
    assert_same(obs_v, obs_r, "reset obs")
    assert_same(info_v, info_r, "reset info")
    rng = np.random.default_rng(seed)
    ends = np.zeros(len(per_env), dtype=int)
    for t in range(steps):
        a = random_actions(rng, vec.action_space.shape)
        out_v, out_r = vec.step(a), ref.step(a)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), out_v, out_r):
            assert_same(x, y, f"{env_id} step {t} {name}")
        ends += out_r[2] | out_r[3]
    return ends


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("env_id", sorted(CASES))
def test_bitwise_parity_with_sync_vector_env_across_autoresets(env_id, mode):
    ends = _parity(env_id, mode)
    assert (ends >= 2).all(), ends  # every env went through at least two autoresets


def test_landing_rows_draw_their_own_noise():
    """Per-row generators: the same seed gives env i the same episode whatever the batch size."""
    one = gym.make_vec("ClarityLanding-v0", num_envs=1)
    three = gym.make_vec("ClarityLanding-v0", num_envs=3)
    one.reset(seed=[5])
    three.reset(seed=[9, 5, 2])
    a = np.zeros((3, 2))
    for _ in range(20):
        _, _, _, _, i1 = one.step(a[:1])
        _, _, _, _, i3 = three.step(a)
    assert i1["site_estimate"][0] == i3["site_estimate"][1]
    assert i3["site_estimate"][0] != i3["site_estimate"][1]


@pytest.mark.parametrize("env_id", ["ClarityLanding-v0", "ClarityPerceive-v0"])
def test_numpy_only_tasks_reject_a_torch_device(env_id):
    with pytest.raises(ValueError, match="device"):
        gym.make_vec(env_id, num_envs=2, device="cpu")
    with pytest.raises(ValueError, match="dtype"):
        gym.make_vec(env_id, num_envs=2, dtype="float32")


@pytest.mark.parametrize("env_id", ["ClarityLanding-v0", "ClarityPerceiveDubins-v0"])
def test_rgb_array_frames_equal_the_single_envs_frames(env_id):
    shared, per_env = CASES[env_id]
    per_env = [per_env[0], {"q0": 0.3}]  # neither ends within the 8 steps
    vec = gym.make_vec(env_id, num_envs=2, render_mode="rgb_array", env_configs=per_env, render_size=64, **shared)
    singles = [gym.make(env_id, render_mode="rgb_array", render_size=64, **shared, **c) for c in per_env]
    vec.reset(seed=3)
    for i, e in enumerate(singles):
        e.reset(seed=3 + i)
    rng = np.random.default_rng(0)
    for _ in range(8):
        a = random_actions(rng, vec.action_space.shape)
        vec.step(a)
        for i, e in enumerate(singles):
            e.step(a[i])
    frames = vec.render()
    for f, e in zip(frames, singles):
        np.testing.assert_array_equal(f, e.render())


@pytest.mark.parametrize("env_id", ["ClarityLanding-v0", "ClarityPerceive-v0", "ClarityPerceiveDubins-v0"])
def test_sb3_adapter_matches_dummy_vec_env(env_id):
    """SB3 sees through ``clarity_gym.sb3`` exactly what its own DummyVecEnv of single envs gives."""
    from stable_baselines3.common.vec_env import DummyVecEnv
    from stable_baselines3.common.vec_env.util import obs_space_info  # noqa: F401  (SB3 can read the spaces)

    from clarity_gym.sb3 import make_sb3_vec_env

    shared, _ = CASES[env_id]
    ours = make_sb3_vec_env(env_id, num_envs=2, **shared)
    ref = DummyVecEnv([lambda: gym.make(env_id, **shared) for _ in range(2)])
    ours.seed(4)
    ref.seed(4)
    o1, o2 = ours.reset(), ref.reset()
    assert_same(o1, o2, "reset")
    rng = np.random.default_rng(1)
    dones = 0
    for t in range(40):
        a = rng.uniform(-1, 1, (2, *ours.action_space.shape)).astype(np.float32)
        (o1, r1, d1, i1), (o2, r2, d2, i2) = ours.step(a), ref.step(a)
        assert_same(o1, o2, f"obs {t}")
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for x, y in zip(i1, i2):
            assert set(x) == set(y), (t, sorted(set(x) ^ set(y)))
            if "terminal_observation" in x:
                assert_same(x["terminal_observation"], y["terminal_observation"], f"terminal obs {t}")
        dones += int(d1.sum())
    assert dones >= 2


@pytest.mark.parametrize("env_id", ["ClarityLanding-v0", "ClarityPerceive-v0"])
def test_sb3_ppo_trains_on_each_native_vector_env(env_id):
    from stable_baselines3 import PPO

    from clarity_gym.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env(env_id, num_envs=4, **CASES[env_id][0])
    model = PPO("MultiInputPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    assert model.num_timesteps == 256
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (4, *venv.action_space.shape)
