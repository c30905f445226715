"""The coverage task's field (truth and estimate beside the clarity map), spatially varying decay and
their checks: calibration of the estimate's error against ``1/q - 1``, decay maps against per-cell
scalar runs, the split filter against the textbook one, determinism, bad input."""

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from clarity_gym.clarity import clarity_step
from clarity_gym.envs.coverage import CoverageConfig, CoverageModel
from clarity_gym.field.kalman import estimate_step, measure, split_parameters

SMALL = dict(grid_shape=(10, 10), R=0.05, horizon=3.0, terminate_at_target=False, start="random", footprint_radius=0.15)


def _run(model, rows, steps, seed=0):
    rngs = [np.random.default_rng(1000 + i) for i in range(rows)]
    state = model.reset_many(rngs)
    act = np.random.default_rng(seed)
    out = [state]
    for _ in range(steps):
        state, *_ = model.step(state, act.uniform(-1, 1, (rows, 2)), rngs)
        out.append(state)
    return out


@pytest.mark.parametrize("Q", [0.5, "map"])
def test_squared_error_is_calibrated_against_the_clarity(Q):
    """With the truth following the filter's model (brownian), E[(m - mu)^2] = 1/q - 1 cell by cell: the
    mean of (m - mu)^2 / (1/q - 1) over cells and seeds is 1, for measured and unmeasured cells."""
    grid = CoverageConfig(**SMALL).grid
    Qv = 0.5 if Q == 0.5 else 0.05 + 0.9 * (grid.centers()[..., 0] > 0.5)
    model = CoverageModel(CoverageConfig(**SMALL, Q=Qv, field="brownian"))
    states = _run(model, rows=300, steps=30)
    last = states[-1]
    P = 1.0 / last.q - 1.0
    ratio = (last.m - last.mu) ** 2 / P
    assert abs(ratio.mean() - 1.0) < 0.05
    decayed_only = 1.0 / clarity_step(0.1, 0.0, Qv, 3.0) - 1.0  # the variance of a never-measured cell
    seen = P < 0.9 * decayed_only
    assert seen.sum() > 3000
    assert abs(ratio[seen].mean() - 1.0) < 0.06
    assert abs(ratio[~seen].mean() - 1.0) < 0.06
    # and the estimate is informative where measured: the error is far below the prior's
    assert ((last.m - last.mu) ** 2)[seen].mean() < 0.2 * decayed_only.mean() if np.ndim(decayed_only) else decayed_only


def test_split_filter_step_equals_a_textbook_kalman_filter():
    """estimate_step after measure(): predict a, update with a measurement of information g, predict a."""
    rng = np.random.default_rng(3)
    mu, P = rng.normal(size=50), rng.uniform(0.01, 9.0, 50)
    gamma = np.where(rng.random(50) < 0.3, 0.0, rng.uniform(0.1, 40.0, 50))
    Q, dt = 0.3, 0.1
    a, g = split_parameters(gamma, Q, dt)
    z = measure(rng.normal(size=50), g, rng.normal(size=50))
    got = estimate_step(mu, P, z, a, g)
    # textbook: P- = P + a; K = P- H' (H P- H' + R)^-1 with H = 1, R = 1/g; mu+ = mu + K (z - mu)
    Pm = P + a
    with np.errstate(divide="ignore"):
        R = 1.0 / g
    K = np.where(g > 0, Pm / (Pm + np.where(g > 0, R, 1.0)), 0.0)
    np.testing.assert_allclose(got, mu + K * (z - mu), rtol=1e-13, atol=1e-14)
    assert np.array_equal(got[gamma == 0], mu[gamma == 0])  # unmeasured cells keep their mean exactly
    # and the variance recursion is the exact clarity step
    Pk = Pm * (1 - K) + a
    np.testing.assert_allclose(1.0 / (1.0 + Pk), clarity_step(1.0 / (1.0 + P), gamma, Q, dt), rtol=1e-13)


def test_decay_map_equals_per_cell_scalar_runs():
    """A two-valued Q map gives, in each region, exactly the clarity of a run with that scalar Q."""
    base = dict(grid_shape=(12, 12), horizon=2.0, terminate_at_target=False)
    grid = CoverageConfig(**base).grid
    left = grid.centers()[..., 0] < 0.5
    Qmap = np.where(left, 0.02, 0.7)
    acts = np.random.default_rng(0).uniform(-1, 1, (20, 1, 2))
    maps = {}
    for key, Q in (("map", Qmap), ("slow", 0.02), ("fast", 0.7)):
        model = CoverageModel(CoverageConfig(**base, Q=Q))
        s = model.reset(np.random.default_rng(0))
        for a in acts:
            s, *_ = model.step(s, a)
        maps[key] = s.q[0]
    assert np.array_equal(maps["map"][left], maps["slow"][left])
    assert np.array_equal(maps["map"][~left], maps["fast"][~left])
    assert not np.array_equal(maps["slow"], maps["fast"])


def test_hotspot_decay_is_drawn_per_episode_and_observed():
    env = gym.make("ClarityCoverage-v0", Q="hotspots", obs_keys=("decay",), grid_shape=(16, 16))
    o1, _ = env.reset(seed=0)
    o2, _ = env.reset(seed=1)
    assert o1["decay"].shape == (256,) and o1["decay"].min() > 0
    assert not np.array_equal(o1["decay"], o2["decay"])
    Q = env.unwrapped.state.Q[0]
    np.testing.assert_array_equal(o2["decay"], Q.reshape(-1).astype(np.float32))
    o3, _ = env.reset(seed=1)
    np.testing.assert_array_equal(o2["decay"], o3["decay"])


@pytest.mark.parametrize("field", ["brownian", "stgp"])
def test_field_env_is_deterministic_under_a_seed_and_passes_the_checker(field):
    from gymnasium.utils.env_checker import check_env

    kw = dict(field=field, obs_keys=("estimate",), grid_shape=(16, 16), horizon=1.0)
    runs = []
    for _ in range(2):
        env = gym.make("ClarityCoverage-v0", **kw)
        obs, info = env.reset(seed=5)
        trace = [obs["estimate"].copy(), info["rmse"]]
        for k in range(8):
            obs, r, *_, info = env.step(np.array([0.5, 0.3 * (k % 3 - 1)], np.float32))
            trace += [obs["estimate"].copy(), info["rmse"], r]
        runs.append(trace)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    check_env(gym.make("ClarityCoverage-v0", **kw).unwrapped, skip_render_check=True)


def test_no_field_keeps_clarity_only_and_the_same_clarity_with_a_field():
    """The truth and estimate never change the clarity map (independent cells)."""
    a = CoverageModel(CoverageConfig(**SMALL))
    b = CoverageModel(CoverageConfig(**SMALL, field="brownian"))
    sa, sb = _run(a, 4, 10), _run(b, 4, 10)
    assert sa[-1].m is None and sa[-1].mu is None and "rmse" not in a.metrics(sa[-1])
    assert np.array_equal(sa[-1].q, sb[-1].q)
    assert np.array_equal(sa[-1].x, sb[-1].x)
    assert np.all(np.isfinite(b.metrics(sb[-1])["rmse"]))


def test_a_hovering_robot_learns_the_field_under_it():
    """Q = 0: a static truth; hovering over a cell drives its estimate to the truth and its clarity to 1."""
    env = gym.make("ClarityCoverage-v0", field="brownian", Q=0.0, R=0.05, start=(0.51, 0.51), horizon=5.0, terminate_at_target=False)
    env.reset(seed=2)
    for _ in range(40):
        env.step(np.zeros(2, np.float32))
    s = env.unwrapped.state
    i, j = env.unwrapped.model.grid.cell_of([0.51, 0.51])
    assert abs(s.m[0, i, j] - s.mu[0, i, j]) < 3 * np.sqrt(1 / s.q[0, i, j] - 1)
    assert s.q[0, i, j] > 0.98
    far = s.q[0] == s.q[0].min()
    assert np.all(s.mu[0][far] == 0.0)  # never measured: the prior mean


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"Q": np.zeros((3, 3))}, "Q"),
        ({"Q": np.full((50, 50), -1.0)}, "Q"),
        ({"Q": "nope"}, "Q"),
        ({"field": "ocean"}, "field"),
        ({"field": "brownian", "q0": 0.0}, "q0"),
        ({"obs_keys": ("estimate",)}, "obs_keys"),
        ({"obs_keys": ("truth",)}, "obs_keys"),
        ({"correlation": "gp"}, "correlation"),
        ({"field": "brownian", "correlation": "gp", "correlation_length_scale": -0.1}, "correlation_length_scale"),
        ({"field": "brownian", "correlation": "gp", "correlation_length_scale": float("nan")}, "correlation_length_scale"),
        ({"field": "brownian", "correlation": "gp", "grid_shape": (70, 70)}, "grid_shape"),
        ({"field": "brownian", "field_kwargs": {"length_scale": 0.1}}, "field_kwargs"),
        ({"field": "stgp", "field_kwargs": {"length_scale": -1.0}}, "length_scale"),
        ({"field": "data"}, "data"),
        ({"field": "data", "field_kwargs": {"data": np.full((100, 4, 4), np.nan), "data_dt": 1.0}}, "NaN"),
        ({"field": "data", "field_kwargs": {"data": np.zeros((100, 4)), "data_dt": 1.0}}, "shape"),
        ({"field": "data", "field_kwargs": {"data": np.zeros((10, 4, 4)), "data_dt": 0.1}}, "horizon"),
        ({"split": "holdout"}, "split"),
    ],
)
def test_bad_field_and_decay_input_is_refused_naming_it(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("ClarityCoverage-v0", **kwargs)
    gym.make("ClarityCoverage-v0").reset(seed=0)  # nothing else broke


def test_split_draws_instances_from_disjoint_seed_ranges():
    kw = dict(target="random", start="random", Q="hotspots", grid_shape=(8, 8), obs_keys=("decay",))
    seen = {}
    for split in ("train", "test"):
        env = gym.make("ClarityCoverage-v0", split=split, **kw)
        seen[split] = [env.reset(seed=s)[0]["decay"].tobytes() for s in range(5)]
    assert not set(seen["train"]) & set(seen["test"])
    env = gym.make("ClarityCoverage-v0", split="test", **kw)
    assert [env.reset(seed=s)[0]["decay"].tobytes() for s in range(5)] == seen["test"]


def test_correlated_filter_at_zero_length_scale_is_the_independent_model():
    """correlation="gp" with correlation_length_scale 0 keeps a diagonal covariance: the clarity map is the exact
    per-cell clarity step of the independent model (the same trajectory, to rounding)."""
    kw = dict(grid_shape=(16, 16), field="brownian", Q=0.2, R=0.05, horizon=3.0, terminate_at_target=False)
    a = gym.make("ClarityCoverage-v0", correlation="gp", correlation_length_scale=0.0, **kw)
    b = gym.make("ClarityCoverage-v0", **kw)
    a.reset(seed=0)
    b.reset(seed=0)
    for k in range(30):
        act = np.array([np.cos(k / 5), np.sin(k / 5)], np.float32)
        a.step(act)
        b.step(act)
    np.testing.assert_allclose(a.unwrapped.state.q, b.unwrapped.state.q, rtol=1e-12, atol=0)
    assert a.unwrapped.state.S.shape == (1, 256)  # the diagonal form


def test_correlated_field_is_calibrated_and_informs_neighbours():
    """With correlation the squared error still matches the marginal variance 1/q - 1, and a measurement
    raises the clarity of cells outside the footprint (which the independent model leaves decaying)."""
    cfg = dict(SMALL, grid_shape=(8, 8), Q=0.3, field="brownian", correlation="gp", correlation_length_scale=0.25)
    model = CoverageModel(CoverageConfig(**cfg))
    last = _run(model, rows=300, steps=20)[-1]
    P = 1.0 / last.q - 1.0
    assert abs(((last.m - last.mu) ** 2 / P).mean() - 1.0) < 0.06
    one = CoverageModel(CoverageConfig(**dict(cfg, start=(0.1, 0.1))))
    s = one.reset(np.random.default_rng(0))
    s, *_ = one.step(s, np.zeros((1, 2)), [np.random.default_rng(1)])
    far = (one.grid.centers()[..., 0] > 0.4) & (one.grid.centers()[..., 1] < 0.3)  # beyond the footprint
    decayed = clarity_step(0.1, 0.0, 0.3, cfg["dt"] if "dt" in cfg else 0.1)
    assert np.all(s.q[0][far] > decayed)


def test_committed_field_model_acts_in_the_baselines_dict_env():
    """The committed PPO policy (trained on the ego observation with the decay map) runs in the
    benchmark's dict env on the test split, through the same evaluation as the baselines."""
    from pathlib import Path

    from agents import policy_factories
    from clarity_gym.evaluation import evaluate

    path = Path(__file__).resolve().parents[1] / "agents" / "models" / "ppo_field_decay.safetensors"
    specs = [f"ppo:{path}", "ergodic-clarity"]
    result = evaluate("ClarityFieldDecay-v0", policy_factories(specs), seeds=[0, 1], env_kwargs={"split": "test"},
                      max_steps=15, progress=False, metrics=["rmse"])
    again = evaluate("ClarityFieldDecay-v0", policy_factories(specs[:1]), seeds=[0, 1], env_kwargs={"split": "test"},
                     max_steps=15, progress=False, metrics=["rmse"])
    first = [r for r in result.runs if r.policy == specs[0]]
    assert len(first) == 2 and all(np.all(np.isfinite(r.metrics["rmse"])) for r in first)
    for a, b in zip(first, again.runs):
        np.testing.assert_array_equal(a.metrics["rmse"], b.metrics["rmse"])
