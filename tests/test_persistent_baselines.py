"""The persistent-monitoring baselines: Fig. 1's T* in the library, periodic-return, dwell-and-move, and
the comparison script's argument checks (short horizons, small maps)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import agents
import clarity_gym  # noqa: F401
from clarity_gym.clarity import clarity_step, information_rate, optimal_dwell_time

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"grid_shape": (8, 8), "horizon": 40.0}


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_t_star_is_the_papers_and_the_scripts(tmp_path):
    g = information_rate(1.0, 20.0)
    t = optimal_dwell_time(0.0, g, 0.001, 36.0, 0.2)
    assert abs(t - 57.4) < 0.1  # the paper's 57.4 s (57.33 s exactly)
    T = np.linspace(0.0, 400.0, 400_001)  # the fine search the script did before
    assert abs(t - T[np.argmax(clarity_step(0.0, g, 0.001, T) / (36.0 + 0.2 * T))]) < 1e-3
    out = _script("fig1_clarity_energy").main(["--out", str(tmp_path / "f.png")])
    assert out["t_star"] == pytest.approx(t, abs=1e-4) and f"{out['t_star']:.2f}" == "57.33"


def test_t_star_broadcasts_and_edges():
    g = information_rate(1.0, 20.0)
    t = optimal_dwell_time([0.0, 0.0, 0.8], g, 0.001, [36.0, 1.0, 0.0], 0.2)
    assert t.shape == (3,) and t[0] > t[1] > 0 and t[2] < 1e-6  # cheaper trips dwell less; p0 = 0 never pays
    for bad in ({"p0": -1.0}, {"p1": 0.0}):
        kw = {"q0": 0.0, "gamma": g, "Q": 0.001, "p0": 36.0, "p1": 0.2, **bad}
        with pytest.raises(ValueError, match="p0 >= 0, p1 > 0"):
            optimal_dwell_time(**kw)


def _run(policy, env, seed, watch=None):
    obs, info = env.reset(seed=seed)
    policy.reset()
    socs, log = [], []
    while True:
        a, st = policy.predict(obs)
        if watch is not None:
            log.append(watch(obs, st))
        obs, _, term, trunc, info = env.step(a)
        socs.append(float(np.min(info["soc"])))
        if term or trunc:
            return info, min(socs), log


def test_periodic_return_on_schedule_and_never_depletes():
    env = gym.make("ClarityPersistent-v0", **{**SMALL, "horizon": 60.0})
    p = agents.make_policy("periodic-return:period=10,nominal=greedy", env)
    steps = round(10.0 / env.unwrapped.config.dt)
    for seed in range(3):
        info, low, log = _run(p, env, seed, lambda o, st: bool(st["returning"][0]))
        assert not info["depleted"] and low > 0
        ret = np.asarray(log)
        starts = np.flatnonzero(ret[1:] & ~ret[:-1]) + 1
        ends = np.flatnonzero(~ret[1:] & ret[:-1]) + 1  # hand-backs
        assert starts[0] == steps and len(starts) >= 2
        for s, e in zip(starts[1:], ends):
            assert s - e == steps  # `period` of nominal flight after each hand-back
        assert p.episode_counts["returns"] == len(starts)
        assert info["time_charging"] > 0


def test_dwell_and_move_dwells_t_star_and_never_depletes():
    env = gym.make("ClarityPersistent-v0", **{**SMALL, "horizon": 120.0})
    p = agents.make_policy("dwell-and-move", env)
    dt = env.unwrapped.config.dt
    centres = p.nominal._centres
    checked = 0
    for seed in range(2):
        def watch(obs, st):
            goal = int(st["nominal.goal"][0])
            on = np.abs(np.asarray(obs["state"], np.float64).reshape(-1)[:2] - centres[goal]).max() < 1e-5
            return goal, on, float(p.nominal.last_dwell[0]), bool(st["returning"][0])

        info, low, log = _run(p, env, seed, watch)
        assert not info["depleted"] and low > 0
        assert p.episode_counts["interventions"] > 0  # the filter took it home at least once
        # visits: from a pick to the next pick; uninterrupted ones hover ceil(T* / dt) steps on the cell
        picks = [i for i, (_, _, t, _) in enumerate(log) if np.isfinite(t)]
        for i, j in zip(picks, picks[1:]):
            if any(r for (_, _, _, r) in log[i:j + 1]):
                continue
            t_star = log[i][2]
            hover = sum(on for (_, on, _, _) in log[i + 1:j])  # at j it is on the cell and leaves
            assert hover == max(int(np.ceil(t_star / dt - 1e-9)), 1)
            checked += t_star > dt
    assert checked > 0


@pytest.mark.parametrize("spec, key", [
    ("periodic-return:period=0", "period"),
    ("periodic-return:period=abc", "period"),
    ("periodic-return:period=1000", "period"),
    ("periodic-return:full=1.5", "full"),
    ("periodic-return:bogus=1", "bogus"),
    ("dwell-and-move:margin=-0.1", "margin"),
    ("dwell-and-move:full=0", "full"),
    ("dwell-and-move:tie_tol=-1", "tie_tol"),
    ("dwell-and-move:wait=3", "wait"),
])
def test_bad_options_name_the_key(spec, key):
    env = gym.make("ClarityPersistent-v0", **SMALL)
    with pytest.raises(ValueError, match=key):
        agents.make_policy(spec, env)


@pytest.mark.parametrize("spec", ["periodic-return", "dwell-and-move"])
def test_needs_a_battery(spec):
    env = gym.make("ClarityCoverageDecay-v0", grid_shape=(8, 8))
    with pytest.raises(ValueError, match="battery"):
        agents.make_policy(spec, env)


@pytest.mark.parametrize("argv, needle", [
    (["--seeds", "0"], "--seeds"),
    (["--seed-start", "-1"], "--seed-start"),
    (["--horizon", "0"], "--horizon"),
    (["--policies", "nope"], "nope"),
    (["--policies", "periodic-return:period=-2"], "period"),
])
def test_script_errors(argv, needle, capsys):
    assert _script("persistent_baselines").main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and needle in err[0]


def test_script_runs(capsys):
    mod = _script("persistent_baselines")
    assert mod.main(["--seeds", "1", "--horizon", "5", "--no-progress",
                     "--policies", "periodic-return:period=2,nominal=greedy,dwell-and-move"]) == 0
    out = capsys.readouterr().out
    assert "periodic-return:period=2,nominal=greedy" in out and "dwell-and-move" in out and "0/1" in out


@pytest.mark.parametrize("spec", ["periodic-return:period=5,nominal=greedy", "dwell-and-move"])
def test_batched_equals_single(spec):
    """A batch of 3 in the native vector env acts as the same policy run alone on each seed."""
    kw = {"grid_shape": (8, 8), "horizon": 30.0}
    venv, env = gym.make_vec("ClarityPersistent-v0", num_envs=3, **kw), gym.make("ClarityPersistent-v0", **kw)
    pv, p1 = agents.make_policy(spec, venv), agents.make_policy(spec, env)
    obs, _ = venv.reset(seed=[0, 1, 2])
    batch = []
    for _ in range(100):
        a, _ = pv.predict(obs)
        batch.append(a[1])
        obs, *_ = venv.step(a)
    o, _ = env.reset(seed=1)
    for t in range(100):
        a, _ = p1.predict(o)
        np.testing.assert_array_equal(a, batch[t])
        o, *_ = env.step(a)
