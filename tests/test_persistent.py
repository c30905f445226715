"""ClarityPersistent-v0 (the coverage model with a battery) and the energy-return filter's guarantee."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from clarity_gym.envs.coverage.energy import EnergyFilter
from clarity_gym.envs.coverage.model import CoverageModel
from clarity_gym.envs.coverage.persistent import PersistentConfig
from clarity_gym.wrappers import EnergyReturn

SMALL = dict(grid_shape=(8, 8), horizon=20.0, charge_rate=0.25)


def _cfg(**kw):
    return PersistentConfig(**{**SMALL, **kw})


# ----------------------------------------------------------------------------------------- the env
@pytest.mark.parametrize("obs_type", ["dict", "ego", "flat", "ego_flat"])
def test_checkers_clean(obs_type):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("ClarityPersistent-v0", obs_type=obs_type, **SMALL)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(gym.make("ClarityPersistent-v0", obs_type=obs_type, **SMALL).unwrapped)
    obs, info = env.reset(seed=0)
    if obs_type in ("dict", "ego"):
        assert obs["soc"].shape == (1,) and obs["station"].shape == (2,)
    else:
        keys = [k for k, _ in env.unwrapped.model.flat_layout()]
        assert keys[-2:] == ["soc", "station"]
    for k in ("soc", "depleted", "time_charging", "reward_deficit_decrease", "reward_depletion"):
        assert k in info
    _, _, _, _, info2 = env.step(env.action_space.sample())
    assert sorted(info2) == sorted(info)


def test_defaults_are_the_decay_benchmark_over_600s():
    cfg = PersistentConfig()
    decay = gym.make("ClarityCoverageDecay-v0").unwrapped.config
    for key in ("grid_shape", "R", "Q", "target", "start", "max_speed", "footprint_radius", "dt", "terminate_at_target"):
        assert getattr(cfg, key) == getattr(decay, key), key
    assert cfg.horizon == 600.0 and cfg.n_steps == 6000
    assert (cfg.p_idle, cfg.battery_capacity) == (0.2, 36.0)  # Fig. 1's p1 and p0


def test_same_clarity_step_as_the_coverage_env():
    """Bitwise the coverage env's observations and rewards while no robot depletes."""
    base = dict(grid_shape=(12, 12), R=0.05, Q=0.15, target="random", start="random", horizon=8.0,
                terminate_at_target=False)
    a = gym.make("ClarityPersistent-v0", **base)
    b = gym.make("ClarityCoverage-v0", **base)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(80):
        for k in ("state", "clarity", "target"):
            assert np.array_equal(oa[k], ob[k])
        act = rng.uniform(-1, 1, 2)
        oa, ra, ta, tra, ia = a.step(act)
        ob, rb, tb, trb, _ = b.step(act)
        assert ra == rb and (ta, tra) == (tb, trb) and not ia["depleted"]


def test_drain_is_exact_for_constant_control_and_depletion_terminates():
    cfg = _cfg(start=(0.9, 0.9), battery_capacity=2.0, horizon=100.0, depletion_penalty=2.5)
    env = gym.make("ClarityPersistent-v0", config=cfg)
    env.reset(seed=0)
    u = np.array([-0.15, 0.2])  # 0.25 m/s, far from the origin's station
    rate = (cfg.p_idle + cfg.p_move * 0.25**2) / cfg.battery_capacity
    for k in range(1, 11):
        _, r, term, _, info = env.step(u / cfg.max_speed)
        assert info["soc"] == pytest.approx(1.0 - k * rate * cfg.dt, abs=1e-12)
    steps = 10
    while not term:
        _, r, term, trunc, info = env.step(np.array([1.0, 0.0]))
        steps += 1
        assert not trunc
    assert info["depleted"] and info["soc"] == 0.0 and info["reward_depletion"] == -2.5
    assert r == pytest.approx(info["reward_deficit_decrease"] - 2.5)


def test_charging_at_the_station():
    cfg = _cfg(start=(0.0, 0.0), soc0=0.5)
    env = gym.make("ClarityPersistent-v0", config=cfg)
    obs, _ = env.reset(seed=0)
    assert np.allclose(obs["station"], 0.0)
    for k in range(1, 6):
        obs, _, _, _, info = env.step(np.zeros(2))
        assert info["soc"] == pytest.approx(0.5 + k * (cfg.charge_rate - cfg.p_idle / cfg.battery_capacity) * cfg.dt)
        assert info["time_charging"] == pytest.approx(k * cfg.dt)


def test_vector_env_matches_single_envs():
    kw = dict(**SMALL, battery_capacity=3.0)
    venv = gym.make_vec("ClarityPersistent-v0", num_envs=3, dtype="float64", **kw)
    envs = [gym.make("ClarityPersistent-v0", **kw) for _ in range(3)]
    vo, _ = venv.reset(seed=5)
    so = [e.reset(seed=5 + i)[0] for i, e in enumerate(envs)]
    rng = np.random.default_rng(1)
    for _ in range(60):  # within one charge (7.5 s at full speed): no episode ends
        for i in range(3):
            for k in ("state", "soc", "station"):
                assert np.array_equal(vo[k][i], so[i][k]), k
        act = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        vo, vr, vt, vtr, vinfo = venv.step(act)
        for i, e in enumerate(envs):
            o, r, t, tr, info = e.step(act[i])
            assert r == vr[i] and t == vt[i] == tr == vtr[i] == False and info["soc"] == vinfo["soc"][i]  # noqa: E712
            so[i] = o


@pytest.mark.parametrize("overrides, key", [
    (dict(station=(1.5, 0.2)), "station"),
    (dict(station=[(0.1, 0.1), (0.2, -0.3)]), "station"),
    (dict(station="home"), "station"),
    (dict(battery_capacity=1.0), "battery_capacity"),  # cannot reach the station from the farthest corner
    (dict(start=(0.9, 0.9), battery_capacity=1.2, return_margin=0.5, station=[(0.0, 0.0), (0.0, 0.2)]), "battery_capacity"),
    (dict(return_margin=-0.1), "return_margin"),
    (dict(charge_rate=0.001), "charge_rate"),  # below the hover drain 0.2 / 36
    (dict(battery_capacity=0.7), "charge_rate"),  # 0.25 below the hover drain 0.2 / 0.7
    (dict(charge_radius=0.0), "charge_radius"),
    (dict(soc0=0.0), "soc0"),
    (dict(p_move=-1.0), "p_move"),
    (dict(depletion_penalty=float("nan")), "depletion_penalty"),
    (dict(dynamics="dubins"), "dynamics"),
])
def test_bad_keys_name_the_key(overrides, key):
    with pytest.raises(ValueError, match=f"'{key}'"):
        gym.make("ClarityPersistent-v0", **{**SMALL, **overrides})


# ----------------------------------------------------------------------------------- the guarantee
def _away(x, rng, model):
    """Adversary: full speed straight away from the nearest station."""
    off, d = model.battery.nearest(x)
    return np.where(d[..., None] > 0, -off / np.maximum(d, 1e-12)[..., None], 1.0)


def _random(x, rng, model):
    return rng.uniform(-1.0, 1.0, x.shape[:2] + (2,))


def _bursts(x, rng, model, _dir={}):
    """Adversary: a random full-speed heading held for 20 steps at a time."""
    key = (id(model), x.shape)
    t = _dir.get(key, (0, None))
    if t[0] % 20 == 0:
        a = rng.normal(size=x.shape[:2] + (2,))
        t = (t[0], a / np.linalg.norm(a, axis=-1, keepdims=True))
    _dir[key] = (t[0] + 1, t[1])
    return t[1]


def _rim(x, rng, model):
    """Adversary: circle the station just outside its charge radius, at full speed."""
    off, d = model.battery.nearest(x)
    r = model.config.charge_radius * 1.5
    tangent = np.stack([-off[..., 1], off[..., 0]], -1)
    want = -off * ((r - d) / np.maximum(d, 1e-12))[..., None] + tangent
    return want / np.maximum(np.linalg.norm(want, axis=-1, keepdims=True), 1e-12)


GUARANTEE_CONFIGS = {
    "corner": dict(battery_capacity=4.0),
    "two-stations": dict(battery_capacity=3.0, station=[(0.2, 0.8), (0.9, 0.1)]),
    "no-margin-no-idle": dict(battery_capacity=2.0, p_idle=0.0, p_move=2.0, return_margin=0.0, station=(0.5, 0.5)),
    "coarse-dt": dict(battery_capacity=5.0, dt=0.25, return_margin=0.0, charge_radius=0.02),
}
COUNTS = {}


@pytest.mark.parametrize("name", sorted(GUARANTEE_CONFIGS))
@pytest.mark.parametrize("adversary", [_random, _away, _bursts, _rim], ids=["random", "away", "bursts", "rim"])
def test_filter_never_depletes_from_any_feasible_start(name, adversary):
    """Seeded-random starts (position uniform, charge uniform in [sigma(x0), 1], a quarter exactly at
    sigma(x0)) under random and adversarial nominal actions: no depletion over many battery cycles."""
    cfg = _cfg(**GUARANTEE_CONFIGS[name], start="random", horizon=1000.0)
    model = CoverageModel(cfg)
    filt = EnergyFilter(model)
    B, T = 128, 1200
    rng = np.random.default_rng(abs(hash((name, adversary.__name__))) % 2**32)
    state = model.reset_many([np.random.default_rng(i) for i in range(B)])
    need = filt.required(state.x)
    state.soc[:] = np.where(np.arange(B)[:, None] % 4 == 0, need, rng.uniform(need, 1.0))
    assert (state.soc >= need).all() and (need <= 1).all()
    returning = np.zeros((B, 1), bool)
    cycles = np.zeros(B)
    for _ in range(T):
        a, back, hit = filt.filter(state.x, state.soc, adversary(state.x, rng, model), returning)
        cycles += (back & ~returning)[:, 0]
        returning = back
        state, _, term, _, m = model.step(state, a.reshape(B, 2))
        assert not m["depleted"].any() and not term.any()
        assert ((state.soc > 0) | model.battery.at_station(state.x)).all()
    COUNTS[(name, adversary.__name__)] = (B, T, int(cycles.sum()))
    if adversary in (_away, _bursts):
        assert cycles.min() >= 2  # the adversary really drained the battery, several times


def test_policy_never_depletes_against_an_adversary():
    """The energy-return policy (float32 observations) around a nominal that flies away from the station."""
    from agents import make_policy
    from agents.base import Policy

    class Away(Policy):
        def act(self, observation, state, deterministic=True):
            off = np.asarray(observation["station"], np.float64)
            d = np.linalg.norm(off, axis=-1, keepdims=True)
            return -off / np.maximum(d, 1e-9), state

    for obs_type in ("dict", "ego"):
        env = gym.make("ClarityPersistent-v0", obs_type=obs_type, **{**SMALL, "horizon": 150.0}, battery_capacity=3.0,
                       station=[(0.5, 0.5), (0.0, 1.0)], return_margin=0.0)
        nominal = Away.from_env(env)
        pol = make_policy("energy-return", env, nominal=nominal)
        for seed in range(3):
            obs, _ = env.reset(seed=seed)
            pol.reset()
            done = False
            while not done:
                a, _ = pol.predict(obs)
                obs, _, term, trunc, info = env.step(a)
                assert not info["depleted"]
                done = term or trunc
            assert trunc and pol.episode_counts["interventions"] > 0


def test_wrapper_counts_interventions_and_never_depletes():
    env = EnergyReturn(gym.make("ClarityPersistent-v0", **{**SMALL, "horizon": 100.0}, battery_capacity=3.0))
    obs, info = env.reset(seed=0)
    assert info["energy_interventions"] == 0.0
    total = 0
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(np.array([1.0, 1.0], np.float32))  # into the far corner
        total += info["energy_intervened"]
        assert not info["depleted"]
        done = term or trunc
    assert trunc and info["energy_interventions"] == total > 0 and info["time_charging"] > 0


def _independent_check(cfg, x, soc, a):
    """s' >= sigma(x') recomputed from the equations (ball-limited velocity, clip to the domain, drain,
    charge at the start position), apart from the filter's code."""
    v, dt, E = cfg.max_speed, cfg.dt, cfg.battery_capacity
    u = np.clip(a, -1, 1) * v
    n = np.linalg.norm(u, axis=-1, keepdims=True)
    u = u * (v / np.maximum(n, v))
    lo, hi = np.array(cfg.bounds)[:, 0], np.array(cfg.bounds)[:, 1]
    x2 = np.clip(x + u * dt, lo, hi)
    st = np.array(cfg.station).reshape(-1, 2)
    d0 = np.linalg.norm(x[..., None, :] - st, axis=-1).min(-1)
    d2 = np.linalg.norm(x2[..., None, :] - st, axis=-1).min(-1)
    s2 = soc - (cfg.p_idle + cfg.p_move * (u * u).sum(-1)) * dt / E + np.where(d0 <= cfg.charge_radius, cfg.charge_rate * dt, 0)
    s2 = np.clip(s2, 0, 1)
    return s2 >= (d2 / v) * (cfg.p_idle + cfg.p_move * v * v) / E + cfg.p_idle * dt / E + cfg.return_margin


def test_filter_intervenes_only_when_needed():
    """A return starts exactly when the nominal action would break the inequality at the next step; a
    nominal that stays within the station's charge radius is never overridden."""
    cfg = _cfg(battery_capacity=3.0, start="random", horizon=1000.0, station=[(0.3, 0.3), (0.8, 0.6)])
    model = CoverageModel(cfg)
    filt = EnergyFilter(model)
    B = 64
    rng = np.random.default_rng(7)
    state = model.reset_many([np.random.default_rng(100 + i) for i in range(B)])
    returning = np.zeros((B, 1), bool)
    starts = 0
    for _ in range(600):
        a_nom = rng.uniform(-1, 1, (B, 1, 2))
        a, back, hit = filt.filter(state.x, state.soc, a_nom, returning)
        new = back & ~returning
        ok = _independent_check(cfg, state.x, state.soc, a_nom)
        assert np.array_equal(new, ~returning & ~ok)  # a return starts iff the nominal breaks the inequality
        assert np.array_equal(a[~back], a_nom[~back])
        starts += int(new.sum())
        returning = back
        state, *_ = model.step(state, a.reshape(B, 2))
    assert starts > B  # several returns each
    # near the station: random actions that keep the robot within the charge radius
    cfg = _cfg(start=(0.3, 0.3), station=(0.3, 0.3), horizon=1000.0, charge_radius=0.05)
    model = CoverageModel(cfg)
    filt = EnergyFilter(model)
    state = model.reset_many([np.random.default_rng(i) for i in range(B)])
    state.soc[:] = rng.uniform(filt.required(state.x), 1.0)
    returning = np.zeros((B, 1), bool)
    for _ in range(500):
        a_nom = rng.uniform(-0.2, 0.2, (B, 1, 2))  # up to 1 cm a step
        off, d = model.battery.nearest(state.x)
        inward = d[..., None] > 0.035  # near the rim: head back in
        a_nom = np.where(inward, off / np.maximum(d, 1e-12)[..., None], a_nom)
        a, returning, hit = filt.filter(state.x, state.soc, a_nom, returning)
        assert not hit.any()
        state, *_ = model.step(state, a.reshape(B, 2))
        assert (model.battery.nearest(state.x)[1] <= cfg.charge_radius).all()


def test_filter_options_and_errors():
    from agents import make_policy

    env = gym.make("ClarityPersistent-v0", **SMALL)
    pol = make_policy("energy-return:margin=0.05,full=0.9,nominal=greedy", env)
    assert pol.filter.margin == 0.05 and pol.filter.full == 0.9 and type(pol.nominal).__name__.startswith("Greedy")
    with pytest.raises(ValueError, match="margin"):
        make_policy("energy-return:margin=-1", env)
    with pytest.raises(ValueError, match="battery"):
        make_policy("energy-return", gym.make("ClarityCoverage-v0", grid_shape=(8, 8)))
    with pytest.raises(ValueError, match="battery"):
        EnergyReturn(gym.make("ClarityCoverage-v0", grid_shape=(8, 8)))
    with pytest.raises(ValueError, match="'margin'"):
        EnergyFilter(CoverageModel(_cfg()), margin=-0.1)
    assert dataclasses.replace(_cfg(), return_margin=0.0).return_margin == 0.0
