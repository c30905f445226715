"""Every config key of every registered id, fuzzed with non-finite, extreme, loosely typed and wrongly shaped
values: each either raises a ValueError / TypeError naming the key at ``gym.make``, or the env constructs,
resets and steps with finite observations and rewards. Limits are checked before anything is allocated."""

import dataclasses
import math
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import load_env_creator

import clarity_gym  # noqa: F401 - registers the env ids
from clarity_gym.config import MAX_RENDER_SIZE, MAX_STEPS
from clarity_gym.envs.team import config as team_config
from clarity_gym.envs.team.config import MAX_ROBOTS, TeamConfig

IDS = sorted(k for k in gym.registry if k.startswith("Clarity"))

#: Small, short versions of each family's envs, so every input runs in milliseconds.
SMALL = {
    "coverage": dict(grid_shape=(6, 6), horizon=1.0, dt=0.1),
    "landing": dict(horizon=1.0, dt=0.05),
    "perceive": dict(horizon=1.0, dt=0.1),
}

VALUES = [
    ("nan", math.nan), ("inf", math.inf), ("-inf", -math.inf), ("subnormal", 5e-324), ("-subnormal", -5e-324),
    ("huge", 1e300), ("-huge", -1e300), ("bigint", 10**12), ("true", True), ("false", False), ("numeric-str", "0.1"),
    ("str", "no"), ("none", None), ("triple", (1.0, 2.0, 3.0)), ("empty", ()), ("nested", [[0.1, 0.2], [0.3, 0.4]]),
    ("array3d", np.ones((2, 2, 2))), ("zero", 0), ("negative", -1), ("dict", {"a": 1}),
    ("tiny", 1e-9), ("large", 1e9), ("-large", -1e9),
]

#: Options inside the dict-valued keys: (key, what the base config needs for them, option).
SUBKEYS = (
    [("field_kwargs", {"field": "stgp"}, k) for k in ("length_scale", "nu", "variance", "time_scale")]
    + [("field_kwargs", {"field": "data"}, k) for k in ("data", "data_dt", "normalise", "variance")]
    + [("Q_kwargs", {"Q": "hotspots"}, k) for k in ("base", "peak", "n_spots", "width")]
    + [("target_kwargs", {"target": "uniform"}, "level")]
    + [("target_kwargs", {"target": "strips"}, k) for k in ("levels", "edges")]
    + [("target_kwargs", {"target": "random"}, k) for k in ("n_blobs", "low", "high", "width", "base")]
)
_GP = {"field": "brownian", "field_kwargs": {}, "correlation": "gp", "correlation_length_scale": 0.1}


def _family(env_id: str) -> str:
    return "landing" if "Landing" in env_id else "perceive" if "Perceive" in env_id else "coverage"


def _cases():
    for env_id in IDS:
        cls = load_env_creator(gym.spec(env_id).entry_point).config_cls
        for f in dataclasses.fields(cls):
            yield pytest.param(env_id, f.name, None, id=f"{env_id}-{f.name}")
        if _family(env_id) == "coverage":
            for key, needs, option in SUBKEYS:
                yield pytest.param(env_id, key, (needs, option), id=f"{env_id}-{key}[{next(iter(needs.values()))}.{option}]")
            if "Team" not in env_id:  # a team's filter keeps independent cells
                for key in ("correlation_length_scale", "correlation_nu"):
                    yield pytest.param(env_id, key, (_GP, None), id=f"{env_id}-{key}[gp]")


def _overrides(env_id, key, sub, value) -> dict:
    kw = dict(SMALL[_family(env_id)])
    if sub is None:
        kw[key] = value
        return kw
    needs, option = sub
    kw.update(needs)
    if option is None:
        kw[key] = value
    elif needs.get("field") == "data":
        kw[key] = {"data": np.random.default_rng(0).standard_normal((30, 6, 6)), "data_dt": 1.0, option: value}
    else:
        kw[key] = {option: value}
    return kw


def _outcome(env_id, kw, names) -> str | None:
    """``None`` when the input is rejected naming one of ``names`` or runs finite, else what went wrong."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gym.make(env_id, **kw)
            obs, _ = env.reset(seed=0)
            for _ in range(3):
                obs, reward, term, trunc, _ = env.step(env.action_space.sample())
                parts = list(obs.values()) if isinstance(obs, dict) else [obs]
                if not all(np.all(np.isfinite(np.asarray(p, dtype=np.float64))) for p in parts + [reward]):
                    return f"non-finite observation or reward {obs!r}, {reward!r}"
                if term or trunc:
                    env.reset()
            env.close()
    except (ValueError, TypeError) as e:
        if any(re.search(rf"\b{re.escape(n)}\b", str(e)) for n in names):
            return None
        return f"{type(e).__name__} not naming {names}: {e}"
    except Exception as e:  # noqa: BLE001 - any other exception is a finding
        return f"{type(e).__name__}: {e}"
    return None


@pytest.mark.parametrize("env_id, key, sub", list(_cases()))
def test_a_fuzzed_config_value_is_rejected_naming_its_key_or_runs_finite(env_id, key, sub):
    names = [key] if sub is None or sub[1] is None else [key, sub[1]]
    failures = []
    for label, value in VALUES:
        problem = _outcome(env_id, _overrides(env_id, key, sub, value), names)
        if problem is not None:
            failures.append(f"{label}: {problem[:300]}")
    assert not failures, "\n".join(failures)


def test_n_robots_above_the_limit_is_rejected_before_any_per_robot_work(monkeypatch):
    calls = []
    real = team_config._per_robot
    monkeypatch.setattr(team_config, "_per_robot", lambda *a: calls.append(a[0]) or real(*a))
    with pytest.raises(ValueError, match=rf"'n_robots' must be an integer >= 1 and <= {MAX_ROBOTS}, got 1000000"):
        TeamConfig(n_robots=10**6)
    assert calls == []
    with pytest.raises(ValueError, match=rf"'n_robots'.*<= {MAX_ROBOTS}"):
        gym.make("ClarityCoverageTeam-v0", n_robots=10**6)


def test_per_robot_values_are_worked_out_once_per_key(monkeypatch):
    calls = []
    real = team_config._per_robot
    monkeypatch.setattr(team_config, "_per_robot", lambda *a: calls.append(a[0]) or real(*a))
    n = 64
    cfg = TeamConfig(grid_shape=(4, 4), n_robots=n, max_speed=[0.5 + 0.001 * i for i in range(n)])
    assert sorted(calls) == ["R", "footprint_radius", "max_speed"]
    assert len(cfg.robot_groups()) == n and cfg.robot_config(n - 1).max_speed == pytest.approx(0.5 + 0.001 * (n - 1))


def test_a_team_of_robots_times_cells_above_the_limit_is_rejected():
    with pytest.raises(ValueError, match="'grid_shape'.*at most"):
        TeamConfig(n_robots=MAX_ROBOTS, grid_shape=(100, 100), sharing="range")


@pytest.mark.parametrize("env_id", ["ClarityCoverageTeam-v0", "ClarityCoverageTeamDecay-v0"])
def test_a_nested_list_decay_map_is_normalised_by_the_team_as_by_the_single_env(env_id):
    Q = (0.01 + 0.001 * np.arange(36).reshape(6, 6)).tolist()
    single = gym.make("ClarityCoverage-v0", grid_shape=(6, 6), Q=Q).unwrapped.config
    env = gym.make(env_id, grid_shape=(6, 6), Q=Q, n_robots=2)
    assert isinstance(env.unwrapped.config.Q, np.ndarray) and np.array_equal(env.unwrapped.config.Q, single.Q)
    env.reset(seed=0)
    for _ in range(3):
        obs, reward, *_ = env.step(env.action_space.sample())
        assert np.isfinite(reward) and all(np.all(np.isfinite(v)) for v in obs.values())


@pytest.mark.parametrize(
    "env_id, kwargs, key",
    [
        ("ClarityCoverage-v0", dict(max_speed=1e300), "max_speed"),
        ("ClarityCoverage-v0", dict(footprint_radius=1e300), "footprint_radius"),
        ("ClarityCoverage-v0", dict(dt=1e-310), "dt"),
        ("ClarityCoverage-v0", dict(horizon=1e9, dt=1e-3), "horizon"),
        ("ClarityCoverage-v0", dict(render_size=1e300), "render_size"),
        ("ClarityCoverage-v0", dict(render_size=MAX_RENDER_SIZE + 1), "render_size"),
        ("ClarityCoverage-v0", dict(trail_length=MAX_STEPS + 1), "trail_length"),
        ("ClarityCoverage-v0", dict(grid_shape=(10**4, 10**4)), "grid_shape"),
        ("ClarityCoverage-v0", dict(Q_kwargs={"n_spots": (1, 10**9)}, Q="hotspots"), "n_spots"),
        ("ClarityLanding-v0", dict(inertia=5e-324), "inertia"),
        ("ClarityPerceive-v0", dict(rate_samples=10**12), "rate_samples"),
        ("ClarityCoverage-v0", dict(correlation="gp", field="brownian", correlation_length_scale=True), "correlation_length_scale"),
        ("ClarityCoverage-v0", dict(correlation="gp", field="brownian", correlation_length_scale="0.1"), "correlation_length_scale"),
        ("ClarityCoverage-v0", dict(correlation="gp", field="brownian", correlation_length_scale=0.1, correlation_nu="1.5"), "correlation_nu"),
        ("ClarityCoverage-v0", dict(field="stgp", field_kwargs={"length_scale": True}), "length_scale"),
        ("ClarityCoverage-v0", dict(field="stgp", field_kwargs={"time_scale": "2"}), "time_scale"),
        ("ClarityCoverage-v0", dict(field="data", field_kwargs={"data": np.zeros((30, 6, 6)), "data_dt": 1.0,
                                                                  "normalise": "no"}), "normalise"),
        ("ClarityCoverage-v0", dict(Q=np.ones((6, 6), bool)), "Q"),
        ("ClarityCoverage-v0", dict(target=np.ones((6, 6), bool)), "target"),
        ("ClarityCoverageTeam-v0", dict(max_speed=["0.5"] * 4), "max_speed"),
        ("ClarityCoverageTeam-v0", dict(terminate_on_collision="no"), "terminate_on_collision"),
    ],
)
def test_extreme_numbers_and_loose_types_are_rejected_naming_the_key(env_id, kwargs, key):
    with pytest.raises(ValueError, match=rf"\b{key}\b"):
        gym.make(env_id, **{"grid_shape": (6, 6), **kwargs} if "Coverage" in env_id and "grid_shape" not in kwargs else kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [dict(field="brownian", correlation="gp", correlation_length_scale=5e-324), dict(field="stgp", field_kwargs={"length_scale": 5e-324})],
)
def test_a_subnormal_length_scale_gives_finite_observations_and_rewards(kwargs):
    env = gym.make("ClarityCoverage-v0", grid_shape=(6, 6), obs_keys=("estimate",), **kwargs)
    env.reset(seed=0)
    for _ in range(5):
        obs, reward, *_ = env.step(env.action_space.sample())
        assert np.isfinite(reward) and all(np.all(np.isfinite(v)) for v in obs.values())
