"""Every env (each registered id and option family, its native vector env, the team's robot-rows and
PettingZoo forms, the correlated filter) deep-copies and pickles, and a copy taken mid-episode continues
bit-identically to the original under the same actions (observations, rewards, flags, infos, frames),
across an episode end; envs shipped to spawned workers do too."""

import copy
import dataclasses
import functools
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import load_env_creator

import clarity_gym  # noqa: F401  (registers the ids)
from clarity_gym._backend import Backend
from clarity_gym.envs.team.parallel import parallel_env
from clarity_gym.field.gp import CorrelatedFilter
from clarity_gym.grid import Grid

IDS = sorted(k for k in gym.registry if k.startswith("Clarity"))
TEAM_IDS = [k for k in IDS if "Team" in k]

FAMILIES = [
    ("ClarityCoverage-v0", {"field": "brownian"}),
    ("ClarityCoverage-v0", {"field": "stgp"}),
    ("ClarityCoverage-v0", {"field": "stgp", "correlation": "gp", "correlation_length_scale": 0.2}),
    ("ClarityCoverage-v0", {"obs_type": "ego"}),
    ("ClarityCoverage-v0", {"dynamics": "dubins"}),
    ("ClarityCoverageTeam-v0", {"sharing": "range"}),
    ("ClarityCoverageTeam-v0", {"obs_type": "ego"}),
    ("ClarityCoverageTeam-v0", {"field": "brownian"}),
    ("ClarityCoverageTeam-v0", {"dynamics": "dubins"}),
    ("ClarityLanding-v0", {"obs_type": "flat"}),
    ("ClarityCoverageTeam-v0", {"render_mode": "rgb_array", "render_size": 48}),  # a viewer made before the copy
    ("ClarityLanding-v0", {"render_mode": "rgb_array", "render_size": 48}),
]
CASES = [(k, {}) for k in IDS] + FAMILIES
CASE_IDS = [f"{k}-{'-'.join(f'{a}={v}' for a, v in kw.items()) or 'default'}" for k, kw in CASES]

WARMUP, STEPS, EPISODE = 2, 8, 6  # copies are taken after WARMUP steps; episodes end at step EPISODE


def small(env_id: str, **kw) -> dict:
    """``kw`` plus a small map, two robots and an episode of ``EPISODE`` steps."""
    cfg = load_env_creator(gym.registry[env_id].entry_point).config_cls()
    out = {"horizon": EPISODE * cfg.dt}
    if hasattr(cfg, "grid_shape"):
        out["grid_shape"] = (10, 10)
    if "n_robots" in {f.name for f in dataclasses.fields(cfg)}:
        out["n_robots"] = 2
    return {**out, **kw}


def assert_same(a, b, where="result"):
    """``a`` and ``b`` equal bit for bit (dicts, sequences, arrays, tensors and scalars)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
        return
    if isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
        return
    if type(a).__module__.startswith("torch"):
        a, b = a.cpu().numpy(), b.cpu().numpy()
    if isinstance(a, np.ndarray) and a.dtype == object:
        assert a.shape == b.shape, where
        for i, (x, y) in enumerate(zip(a.ravel(), b.ravel())):
            assert_same(x, y, f"{where}[{i}]")
        return
    assert type(a) is type(b), where
    np.testing.assert_array_equal(a, b, err_msg=where, strict=True)


def copies(env):
    """A deep copy and a pickle round trip of ``env``."""
    return [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]


def run_gym(envs, steps, rng, reset_on_end):
    """Step every env in ``envs`` with the same actions; each step's results, per env."""
    out = [[] for _ in envs]
    space = envs[0].action_space
    for _ in range(steps):
        a = rng.uniform(-1.2, 1.2, space.shape).astype(space.dtype)
        for env, log in zip(envs, out):
            result = env.step(a)
            log.append(result)
            if reset_on_end and (result[2] or result[3]):
                log.append(env.reset())
            if env.render_mode is not None:
                log.append(env.render())
    return out


def check_continuation(env, reset_on_end):
    rng = np.random.default_rng(1)
    env.reset(seed=3)
    run_gym([env], WARMUP, rng, reset_on_end)
    envs = [env, *copies(env)]
    logs = run_gym(envs, STEPS, rng, reset_on_end)
    for log in logs[1:]:
        assert_same(logs[0], log)
    for e in envs:
        e.close()


@pytest.mark.parametrize(("env_id", "kw"), CASES, ids=CASE_IDS)
def test_single_env_copies_continue_bit_identically(env_id, kw):
    check_continuation(gym.make(env_id, **small(env_id, **kw)), reset_on_end=True)


@pytest.mark.parametrize(("env_id", "kw"), CASES, ids=CASE_IDS)
def test_vector_env_copies_continue_bit_identically(env_id, kw):
    check_continuation(gym.make_vec(env_id, 2, **small(env_id, **kw)), reset_on_end=False)


@pytest.mark.parametrize(
    ("env_id", "kw"),
    [("ClarityCoverage-v0", {"device": "cpu"}), ("ClarityCoverageTeam-v0", {"robot_rows": True}),
     ("ClarityCoverageTeam-v0", {"robot_rows": True, "sharing": "range"})],
    ids=["torch", "robot-rows", "robot-rows-range"],
)
def test_other_vector_forms_copy(env_id, kw):
    if "device" in kw:
        pytest.importorskip("torch")
    check_continuation(gym.make_vec(env_id, 2, **small(env_id, **kw)), reset_on_end=False)


@pytest.mark.parametrize("device", [None, "cpu"])
def test_correlated_filter_copies_continue_bit_identically(device):
    if device is not None:
        pytest.importorskip("torch")
    filt = CorrelatedFilter(Grid((6, 6)), 0.3, device=device)
    rng = np.random.default_rng(0)
    B, n, k = 2, filt.n, 4
    Q = filt._asarray(rng.uniform(0.1, 1.0, (B, n)))  # a per-cell map: the filter caches its noise

    def run(f, mu, S, steps):
        out = []
        for t in range(steps):
            idx = np.stack([np.random.default_rng(10 * t + b).choice(n, k, replace=False) for b in range(B)])
            mu, S = f.step(mu, S, Q, np.full((B, k), 2.0), idx, np.full((B, k), 0.5), 0.1)
            out.append((Backend.copy(mu), Backend.copy(S)))
        return out

    mu, S = filt.prior(0.2, B)
    run(filt, mu, S, 2)
    logs = [run(f, Backend.copy(mu), Backend.copy(S), 3) for f in [filt, *copies(filt)]]
    for log in logs[1:]:
        assert_same(logs[0], log)


@pytest.mark.parametrize(
    ("env_id", "kw"),
    [(k, {}) for k in TEAM_IDS] + [("ClarityCoverageTeam-v0", {"sharing": "range"}), ("ClarityCoverageTeam-v0", {"obs_type": "ego"})],
    ids=[*TEAM_IDS, "range", "ego"],
)
def test_pettingzoo_env_copies_continue_bit_identically(env_id, kw):
    env = parallel_env(env_id, **small(env_id, **kw))
    rng = np.random.default_rng(1)
    env.reset(seed=3)

    def run(envs, steps):
        out = [[] for _ in envs]
        for _ in range(steps):
            actions = {a: rng.uniform(-1.2, 1.2, 2).astype(np.float32) for a in env.possible_agents}
            for e, log in zip(envs, out):
                log.append(e.step({a: actions[a] for a in e.agents}))
                log.append(e.state())
                if not e.agents:
                    log.append(e.reset())
        return out

    run([env], WARMUP)
    logs = run([env, *copies(env)], STEPS)
    for log in logs[1:]:
        assert_same(logs[0], log)


@pytest.mark.parametrize(
    ("env_id", "kw"),
    [("ClarityCoverageTeam-v0", {"sharing": "range"}), ("ClarityCoverage-v0", {"field": "stgp", "correlation": "gp", "correlation_length_scale": 0.2})],
    ids=["team", "gp"],
)
def test_envs_sent_to_spawned_workers_continue(env_id, kw):
    """Envs built and stepped here, then shipped mid-episode (by the standard pickle, as multiprocessing
    sends task arguments) to ``spawn`` workers, step there as here."""
    envs = [gym.make(env_id, **small(env_id, **kw)) for _ in range(2)]
    rng = np.random.default_rng(1)
    for i, e in enumerate(envs):
        e.reset(seed=i)
        run_gym([e], WARMUP, rng, reset_on_end=False)
    vec = gym.vector.AsyncVectorEnv([functools.partial(pickle.loads, pickle.dumps(e)) for e in envs], context="spawn")
    try:
        for _ in range(EPISODE - WARMUP):  # within the episode: no autoreset
            a = rng.uniform(-1.2, 1.2, vec.action_space.shape).astype(np.float32)
            obs, rewards, terms, truncs, infos = vec.step(a)
            for i, e in enumerate(envs):
                o, r, term, trunc, info = e.step(a[i])
                assert_same({k: v[i] for k, v in obs.items()}, o)
                assert (rewards[i], terms[i], truncs[i]) == (r, term, trunc)
                assert infos["mean_deficit"][i] == info["mean_deficit"]
    finally:
        vec.close()
