"""The coverage envs on the torch backend (``gym.make_vec(env_id, N, device=...)``), teams and fields
included: the same coverage model, equal to the numpy backend to float rounding over episodes with
autoresets, for every sharing rule, observation type, per-robot setting and field truth."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import clarity_gym  # noqa: F401

CASES = [
    ("ClarityCoverageTeamDecay-v0", {}),
    ("ClarityCoverageTeam-v0", {"sharing": "range", "comm_radius": 0.3}),
    ("ClarityCoverageTeam-v0", {"obs_type": "ego", "min_separation": 0.05}),
    ("ClarityCoverageTeamDecay-v0", {"obs_type": "ego", "sharing": "range"}),
    ("ClarityCoverageTeam-v0", {"max_speed": (0.5, 0.3, 0.4, 0.2), "R": (0.5, 0.2, 0.5, 1.0)}),
    ("ClarityCoverageTeam-v0", {"n_robots": 1}),
    ("ClarityFieldDecay-v0", {}),
    ("ClarityCoverage-v0", {"field": "brownian"}),
    ("ClarityCoverage-v0", {"field": "stgp", "correlation": "gp"}),
    ("ClarityCoverage-v0", {"field": "data", "field_kwargs": {"data": np.random.default_rng(1).normal(size=(40, 8, 8)),
                                                              "data_dt": 1.0}}),
    ("ClarityCoverageTeamDecay-v0", {"field": "brownian", "obs_keys": ("decay", "estimate")}),
    ("ClarityCoverageTeam-v0", {"field": "stgp", "obs_keys": ("estimate",)}),
]


def _leaves(info, prefix=""):
    for k, v in info.items():
        if isinstance(v, dict):
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield prefix + k, v


@pytest.mark.parametrize("env_id,kwargs", CASES, ids=[f"{i}-{k}" for i, k in CASES])
def test_torch_team_equals_numpy_to_float_rounding(env_id, kwargs):
    small = {"grid_shape": (16, 16), "horizon": 3.0, **kwargs}
    a = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", dtype="float64", **small)
    b = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", dtype="float64", device="cpu", **small)
    (oa, ia), (ob, ib) = a.reset(seed=3), b.reset(seed=3)
    assert isinstance(ob["clarity" if "clarity" in ob else "position"], torch.Tensor)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(70):  # 30 steps an episode: two autoresets
        act = rng.uniform(-1, 1, a.action_space.shape).astype(np.float32)
        ra, rb = a.step(act), b.step(torch.as_tensor(act))
        assert set(ra[0]) == set(rb[0])
        for k in ra[0]:
            np.testing.assert_allclose(ra[0][k], rb[0][k].numpy(), rtol=1e-6, atol=1e-7, err_msg=k)
        np.testing.assert_allclose(ra[1], rb[1].numpy(), rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(ra[2], rb[2].numpy())
        np.testing.assert_array_equal(ra[3], rb[3].numpy())
        info_a, info_b = dict(_leaves(ra[4])), dict(_leaves(rb[4]))
        assert set(info_a) == set(info_b)
        for k in info_a:
            if k.startswith("final_obs"):
                continue
            va, vb = info_a[k], info_b[k]
            if isinstance(va, np.ndarray) and va.dtype != object:
                np.testing.assert_allclose(va, np.asarray(vb), rtol=1e-9, atol=1e-12, err_msg=k)
        ends += int(ra[3].sum())
    assert ends >= 3


@pytest.mark.parametrize("seed", range(4))
def test_fused_step_on_torch_equals_numpy(seed):
    """One fused step of heterogeneous robots on shared maps with a decay map: torch = numpy to rounding,
    and so are the seen cells and their rates."""
    from clarity_gym.envs.coverage.config import CoverageConfig
    from clarity_gym.grid import Grid, fuse_clarity_map

    rng = np.random.default_rng(seed)
    grid = Grid((24, 24), ((0.0, 1.0), (0.0, 1.0)))
    sensors = [CoverageConfig(grid_shape=(24, 24), footprint_radius=r, R=R).make_sensor() for r, R in [(0.1, 0.5), (0.15, 0.2)]]
    M = 5
    q = rng.uniform(0, 1, (M, 24, 24))
    Q = rng.uniform(0, 0.3, (M, 24, 24))
    sensing = [(rng.uniform(0, 1, (9, 2)), s, rng.integers(0, M, 9)) for s in sensors]
    a, seen_a = fuse_clarity_map(q, Q, sensing, grid, 0.1, return_seen=True)
    t = [(torch.as_tensor(x), s, torch.as_tensor(rows)) for x, s, rows in sensing]
    b, seen_b = fuse_clarity_map(torch.as_tensor(q), torch.as_tensor(Q), t, grid, 0.1, return_seen=True)
    np.testing.assert_allclose(b.numpy(), a, rtol=1e-12, atol=1e-15)
    assert not np.array_equal(a, q)  # the robots saw something
    for sa, sb in zip(seen_a, seen_b):
        for u, v in zip(sa, sb):
            np.testing.assert_allclose(v.numpy(), u, rtol=1e-12)


BATTERY = {"ClarityPersistent-v0": {"start": (0.02, 0.01)},
           "ClarityPersistentTeam-v0": {"start": [(0.02, 0.01), (0.01, 0.02), (0.0, 0.03)]}}


@pytest.mark.parametrize("obs_type", ["dict", "ego"])
@pytest.mark.parametrize("env_id", sorted(BATTERY))
def test_torch_battery_equals_numpy_through_charging_queueing_and_depletion(env_id, obs_type):
    """The battery ids on torch: robots start at the station (a team queues there), fly off on a small
    battery and deplete; state of charge, the queue, rewards, flags and observations equal numpy's."""
    # charge_radius 0.06: a full-speed step from the station at the corner (0, 0) ends exactly 0.05 away, where
    # a last-bit difference of the positions would decide whether the robot is at the station
    kw = {"grid_shape": (16, 16), "obs_type": obs_type, "battery_capacity": 3.0, "charge_rate": 0.2,
          "charge_radius": 0.06, **BATTERY[env_id]}
    a = gym.make_vec(env_id, num_envs=4, vectorization_mode="vector_entry_point", dtype="float64", **kw)
    b = gym.make_vec(env_id, num_envs=4, vectorization_mode="vector_entry_point", dtype="float64", device="cpu", **kw)
    a.reset(seed=3), b.reset(seed=3)
    rng = np.random.default_rng(0)
    depleted, charged, waited = 0, 0.0, 0.0
    for t in range(200):
        act = rng.uniform(-1, 1, a.action_space.shape).astype(np.float32) * (0.05 if t < 40 else 1.0)
        ra, rb = a.step(act), b.step(torch.as_tensor(act))
        for k in ra[0]:
            np.testing.assert_allclose(ra[0][k], rb[0][k].numpy(), rtol=1e-6, atol=1e-7, err_msg=k)
        np.testing.assert_allclose(ra[1], rb[1].numpy(), rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(ra[2], rb[2].numpy())
        np.testing.assert_array_equal(ra[3], rb[3].numpy())
        for k in ("soc", "soc_min", "time_charging", "time_waiting", "depleted"):
            if k in ra[4]:
                np.testing.assert_allclose(np.asarray(ra[4][k], float), rb[4][k].double().numpy(), rtol=1e-12, err_msg=k)
        depleted += int(ra[2].sum())
        charged = max(charged, float(ra[4]["time_charging"].max()))
        waited = max(waited, float(np.max(ra[4].get("time_waiting", 0.0))))
    assert depleted >= 4 and charged > 1.0  # every env ran dry once, after charging
    assert waited > 1.0 or env_id == "ClarityPersistent-v0"  # the team queued at the station


@pytest.mark.parametrize("env_id", sorted(BATTERY))
def test_energy_filter_on_a_torch_vector_env_acts_as_on_numpy(env_id):
    """VectorEnergyReturn reads a torch env's state on the host: the same interventions, never a depletion."""
    from clarity_gym.wrappers import VectorEnergyReturn

    kw = {"grid_shape": (16, 16), "battery_capacity": 5.0, "charge_rate": 0.2}
    a = VectorEnergyReturn(gym.make_vec(env_id, num_envs=3, dtype="float64", **kw))
    b = VectorEnergyReturn(gym.make_vec(env_id, num_envs=3, dtype="float64", device="cpu", **kw))
    a.reset(seed=1), b.reset(seed=1)
    rng = np.random.default_rng(0)
    interventions = 0
    for _ in range(250):
        act = rng.uniform(-1, 1, a.action_space.shape).astype(np.float32)
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[4]["energy_intervened"], rb[4]["energy_intervened"])
        np.testing.assert_allclose(ra[1], rb[1].numpy(), rtol=1e-9, atol=1e-12)
        assert not ra[2].any() and not rb[2].numpy().any()
        interventions += int(ra[4]["energy_intervened"].sum())
    assert interventions > 50


@pytest.mark.parametrize("env_id", ["ClarityCoverage-v0", "ClarityCoverageTeamDecay-v0", "ClarityPersistent-v0"])
def test_a_bad_device_is_a_clear_error_naming_it(env_id):
    with pytest.raises(ValueError, match="device 'tpu9'|got 'tpu9'"):
        gym.make_vec(env_id, num_envs=2, device="tpu9")
    if not torch.cuda.is_available():  # a CPU-only torch: 'cuda' is refused by name, not by torch's assertion
        with pytest.raises(ValueError, match="device 'cuda'.*no CUDA device"):
            gym.make_vec(env_id, num_envs=2, device="cuda")
