"""VectorEnergyReturn: the energy filter on the native vector env equals EnergyReturn on each single env,
row by row, across autoresets (both modes), for one robot and for a team."""

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from clarity_gym.wrappers import EnergyReturn, VectorEnergyReturn

ONE = dict(grid_shape=(8, 8), horizon=12.0, charge_rate=0.5, battery_capacity=2.0)
TEAM = dict(grid_shape=(8, 8), horizon=12.0, charge_rate=1.0, battery_capacity=3.0)


def _far(rng, shape):
    """Mostly full speed toward the far corner (the filter must act), sometimes random."""
    a = np.ones(shape)
    return np.where(rng.random(shape[:-1] + (1,)) < 0.3, rng.uniform(-1, 1, shape), a)


@pytest.mark.parametrize("env_id, kw", [("ClarityPersistent-v0", ONE), ("ClarityPersistentTeam-v0", TEAM)],
                         ids=["one", "team"])
@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_vector_filter_equals_the_single_wrapper_row_by_row(env_id, kw, mode):
    n, steps = 4, 250  # 120 steps an episode: two autoresets each
    venv = VectorEnergyReturn(gym.make_vec(env_id, num_envs=n, dtype="float64", autoreset_mode=mode, **kw),
                              margin=0.03)
    envs = [EnergyReturn(gym.make(env_id, **kw), margin=0.03) for _ in range(n)]
    vo, vinfo = venv.reset(seed=11)
    so = [e.reset(seed=11 + i)[0] for i, e in enumerate(envs)]
    rng = np.random.default_rng(0)
    done = np.zeros(n, bool)
    shape = venv.single_action_space.shape
    hits = ends = 0
    for _ in range(steps):
        for i in range(n):
            for k in vo:
                assert np.array_equal(vo[k][i], so[i][k]), k
        act = _far(rng, (n, *shape))
        vo, vr, vt, vtr, vinfo = venv.step(act)
        for i, e in enumerate(envs):
            if mode == "NextStep" and done[i]:  # the vector row restarts, its action ignored
                so[i], info = e.reset()
                assert vr[i] == 0.0 and not (vt[i] or vtr[i])
            else:
                o, r, t, tr, info = e.step(act[i])
                assert r == vr[i] and (t, tr) == (vt[i], vtr[i])
                so[i] = o
                if mode == "SameStep" and (t or tr):
                    fin = vinfo["final_info"]
                    for k in ("energy_intervened", "energy_returning", "energy_interventions"):
                        assert fin[k][i] == info[k], k
                    so[i], info = e.reset()
                hits += info["energy_intervened"]
            for k in ("energy_intervened", "energy_returning", "energy_interventions"):
                assert vinfo[k][i] == info[k] and vinfo[f"_{k}"][i], k
        done = vt | vtr
        ends += int(done.sum())
    assert ends >= 2 * n and hits > n  # autoresets happened and the filter acted


def test_vector_filter_needs_a_battery_and_reset():
    with pytest.raises(ValueError, match="battery"):
        VectorEnergyReturn(gym.make_vec("ClarityCoverage-v0", num_envs=2, grid_shape=(8, 8)))
    venv = VectorEnergyReturn(gym.make_vec("ClarityPersistent-v0", num_envs=2, **ONE))
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="'margin'"):
        VectorEnergyReturn(gym.make_vec("ClarityPersistent-v0", num_envs=2, **ONE), margin=-1)
    venv.reset(seed=0)
    _, info = venv.reset(options={"reset_mask": np.array([True, False])})
    assert info["energy_interventions"].tolist() == [0.0, 0.0]


def test_vector_filter_shares_the_filter_math():
    """One implementation: the vector wrapper's filter is an EnergyFilter of the vector env's model."""
    from clarity_gym.envs.coverage.energy import EnergyFilter

    venv = VectorEnergyReturn(gym.make_vec("ClarityPersistentTeam-v0", num_envs=2, **TEAM))
    assert type(venv.filter) is EnergyFilter and venv.filter.queue and venv.filter.model is venv.env.unwrapped.model
