"""The team energy filter (the queue reserve and the pad rule) and the station scheduler on
ClarityPersistentTeam-v0: random and adversarial nominal actions never deplete a robot, nor empty one
waiting in the station's queue."""

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from clarity_gym.envs.coverage.energy import EnergyFilter
from clarity_gym.envs.coverage.model import CoverageModel
from clarity_gym.envs.team.persistent import PersistentTeamConfig
from clarity_gym.wrappers import EnergyReturn

SMALL = dict(grid_shape=(8, 8), horizon=20.0, charge_rate=1.0, battery_capacity=3.0)


def _cfg(**kw):
    return PersistentTeamConfig(**{**SMALL, **kw})


def _away(x, rng, model):
    """Adversary: every robot at full speed straight away from its nearest station (they drain together,
    so they come home together: the queue)."""
    off, d = model.battery.nearest(x)
    return np.where(d[..., None] > 0, -off / np.maximum(d, 1e-12)[..., None], 1.0)


def _random(x, rng, model):
    return rng.uniform(-1.0, 1.0, x.shape[:2] + (2,))


def _park(x, rng, model):
    """Adversary: fly to the nearest station and stay on it (would hold the station for ever)."""
    off, d = model.battery.nearest(x)
    v = model.config.max_speed * model.config.dt
    return off / np.maximum(d, v)[..., None]


def _rim(x, rng, model):
    """Adversary: circle the station just outside its charge radius, at full speed, dipping in now and then."""
    off, d = model.battery.nearest(x)
    r = model.config.charge_radius * rng.choice([0.5, 1.5], size=d.shape)
    tangent = np.stack([-off[..., 1], off[..., 0]], -1)
    want = -off * ((r - d) / np.maximum(d, 1e-12))[..., None] + tangent
    return want / np.maximum(np.linalg.norm(want, axis=-1, keepdims=True), 1e-12)


CONFIGS = {
    "three": dict(),
    "four-centre-station": dict(n_robots=4, station=(0.5, 0.5), battery_capacity=4.0, charge_rate=1.5),
    "two-stations": dict(station=[(0.0, 0.0), (1.0, 1.0)]),
    "coarse-dt-no-margin": dict(dt=0.25, return_margin=0.0, charge_radius=0.1, battery_capacity=5.0),
}
STATS = {}


@pytest.mark.parametrize("name", sorted(CONFIGS))
@pytest.mark.parametrize("adversary", [_random, _away, _park, _rim], ids=["random", "away", "park", "rim"])
def test_team_filter_never_depletes_nor_empties_in_the_queue(name, adversary):
    """Seeded-random starts (positions uniform, charges uniform in [sigma(x0), 1], a quarter exactly at
    sigma(x0)): no robot depletes, and every charge stays >= the margin, waiting robots included."""
    cfg = _cfg(**CONFIGS[name], horizon=1000.0)
    model = CoverageModel(cfg)
    filt = EnergyFilter(model)
    B, T, N = 48, 400, cfg.n_robots
    rng = np.random.default_rng(abs(hash((name, adversary.__name__))) % 2**32)
    state = model.reset_many([np.random.default_rng(i) for i in range(B)])
    need = filt.required(state.x)
    state.soc[:] = np.where(np.arange(B)[:, None] % 4 == 0, need, rng.uniform(need, 1.0))
    assert (need <= 1).all()
    returning = np.zeros((B, N), bool)
    returns = 0
    for _ in range(T):
        a, back, _ = filt.filter(state.x, state.soc, adversary(state.x, rng, model), returning)
        returns += int((back & ~returning).sum())
        returning = back
        state, _, term, _, m = model.step(state, a.reshape(B, N, 2))
        assert not m["depleted"].any() and not term.any()
        assert (state.soc >= filt.margin - 1e-9).all()
        assert ((state.soc > 0) | model.battery.at_station(state.x)).all()
    STATS[(name, adversary.__name__)] = (returns, float(state.time_waiting.sum()))
    if adversary is _away:
        assert returns >= 2 * B * N and state.time_waiting.sum() > 0  # many returns, and robots queued


def test_queue_reserve_is_the_stated_margin():
    """W = (N - 1) S p_idle dt / E_cap with S = ceil(full / g) + 3 L + 1, L = floor(2 r / (v dt)) + 1."""
    cfg = _cfg()
    f = EnergyFilter(CoverageModel(cfg))
    g = (cfg.charge_rate - cfg.p_idle / cfg.battery_capacity) * cfg.dt
    L = int(np.floor(2 * cfg.charge_radius / (cfg.max_speed * cfg.dt))) + 1
    S = int(np.ceil(1.0 / g)) + 3 * L + 1
    assert (f.leave_steps, f.stay_steps) == (L, S)
    assert f.wait == pytest.approx(2 * S * cfg.p_idle * cfg.dt / cfg.battery_capacity)
    one = EnergyFilter(CoverageModel(_cfg(n_robots=1)))
    assert one.wait == 0.0 and not one.queue
    assert f.required(np.zeros((1, 3, 2)))[0, 0] == pytest.approx(one.required(np.zeros((1, 1, 2)))[0, 0] + f.wait)


def test_pad_rule_keeps_nominal_robots_off_the_station():
    cfg = _cfg(horizon=1000.0)
    model = CoverageModel(cfg)
    filt = EnergyFilter(model)
    B, N = 32, 3
    state = model.reset_many([np.random.default_rng(i) for i in range(B)])
    rng = np.random.default_rng(0)
    returning = np.zeros((B, N), bool)
    for _ in range(300):
        was = returning
        a, returning, _ = filt.filter(state.x, state.soc, _park(state.x, rng, model), returning)
        state, *_ = model.step(state, a.reshape(B, N, 2))
        at = model.battery.at_station(state.x)
        assert not (at & ~returning & ~was).any()  # only robots that return (or just handed back) are on it


@pytest.mark.parametrize("kw, key", [
    (dict(full=0.2), "full"),  # below the reserve at the station
    (dict(margin=-0.1), "margin"),
])
def test_team_filter_bad_options(kw, key):
    with pytest.raises(ValueError, match=f"'{key}'"):
        EnergyFilter(CoverageModel(_cfg()), **kw)


def test_team_filter_bad_configs():
    with pytest.raises(ValueError, match="'soc0'"):  # the start cannot afford the queue reserve
        EnergyFilter(CoverageModel(_cfg(soc0=0.4)))
    with pytest.raises(ValueError, match="'station'"):  # the leave path runs into the other station
        EnergyFilter(CoverageModel(_cfg(station=[(0.0, 0.0), (0.12, 0.12)])))


def test_wrapper_on_the_team_env():
    env = EnergyReturn(gym.make("ClarityPersistentTeam-v0", **{**SMALL, "horizon": 60.0}))
    assert env.filter.queue and env.filter.wait > 0
    env.reset(seed=0)
    done, low = False, 1.0
    while not done:
        _, _, term, trunc, info = env.step(np.ones((3, 2), np.float32))  # all into the far corner
        low = min(low, info["soc_min"])
        done = term or trunc
    assert trunc and not info["depleted"] and info["energy_interventions"] > 0 and low >= env.filter.margin - 1e-9


def test_without_the_queue_reserve_robots_empty_in_the_queue():
    """The same adversary with W set to 0 (the one-robot filter on a team): robots that come home together
    run empty waiting for the station (no depletion by the env's rule, at the station, but no reserve)."""
    cfg = _cfg(horizon=1000.0)
    model = CoverageModel(cfg)
    filt = EnergyFilter(model)
    filt.wait = 0.0
    B, N = 48, 3
    rng = np.random.default_rng(1)
    state = model.reset_many([np.random.default_rng(i) for i in range(B)])
    returning = np.zeros((B, N), bool)
    empty = 0
    for _ in range(400):
        a, returning, _ = filt.filter(state.x, state.soc, _away(state.x, rng, model), returning)
        state, *_ = model.step(state, a.reshape(B, N, 2))
        empty += int((state.soc <= 0).sum())
    assert empty > 0


# ------------------------------------------------------------------------------ the station scheduler
def test_station_scheduler_sends_robots_home_one_at_a_time():
    from agents import make_policy

    env = gym.make("ClarityPersistentTeam-v0", **{**SMALL, "horizon": 40.0})
    pol = make_policy("station-scheduler:nominal=team-greedy", env)
    assert pol.filter.queue and type(pol.nominal).__name__.startswith("TeamGreedy")
    obs, _ = env.reset(seed=0)
    pol.reset()
    done, low = False, 1.0
    while not done:
        a, _ = pol.predict(obs)
        obs, _, term, trunc, info = env.step(a)
        low = min(low, info["soc_min"])
        done = term or trunc
    assert trunc and not info["depleted"] and low >= pol.filter.margin - 1e-6
    assert pol.episode_counts["scheduled"] > 0


@pytest.mark.parametrize("spec, kw, match", [
    ("station-scheduler:margin=-1", {}, "margin"),
    ("station-scheduler:full=0", {}, "full"),
    ("station-scheduler", dict(station=[(0.0, 0.0), (1.0, 1.0)]), "'station'"),
    ("energy-return:full=0.1", {}, "'full'"),
])
def test_station_scheduler_bad_options(spec, kw, match):
    from agents import make_policy

    env = gym.make("ClarityPersistentTeam-v0", **SMALL, **kw)
    with pytest.raises(ValueError, match=match):
        make_policy(spec, env)


def test_energy_return_on_a_team_defaults_to_team_ergodic():
    from agents import make_policy

    pol = make_policy("energy-return", gym.make("ClarityPersistentTeam-v0", **SMALL))
    assert type(pol.nominal).__name__ == "TeamErgodicPolicy" and pol.filter.wait > 0
