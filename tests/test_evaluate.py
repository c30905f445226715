"""The evaluation harness (clarity_gym.evaluation) and ``clarity-gym evaluate``."""

from __future__ import annotations

import csv

import numpy as np
import pytest

import clarity_gym
from agents import POLICIES, Policy, policy_factories, register_policy
from agents.options import parse_assignments, split_policy_specs
from clarity_gym.cli import main
from clarity_gym.evaluation import evaluate as evaluate_policies
from clarity_gym.evaluation import mean_ci, student_t_975, summary_rows


def evaluate(env_id, specs, *args, **kwargs):
    """The harness on registered policy specs, as ``clarity-gym evaluate`` runs it."""
    return evaluate_policies(env_id, policy_factories(specs), *args, **kwargs)


def test_evaluate_command_end_to_end(tmp_path, capsys):
    out = tmp_path / "ev"
    rc = main(["evaluate", "--seeds", "2", "--steps", "15", "--out", str(out), "--no-progress",
               "--env-kwargs", "start=random", "grid_shape=(20,20)"])
    assert rc == 0
    text = capsys.readouterr().out
    for name in ("greedy", "ergodic-uniform", "ergodic-clarity", "mean_error_final", "mean_deficit_avg", "wall_s"):
        assert name in text
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * 2 * 16
    assert {"policy", "seed", "step", "mean_error", "mean_deficit", "t", "return"} <= set(rows[0])
    assert {r["policy"] for r in rows} == {"greedy", "ergodic-uniform", "ergodic-clarity"}
    # the random start makes the two seeds differ
    g = [r for r in rows if r["policy"] == "greedy" and r["step"] == "15"]
    assert g[0]["mean_error"] != g[1]["mean_error"]
    png = (out / "mean_error.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_evaluate_notes_when_seeds_do_not_matter(tmp_path, capsys):
    rc = main(["evaluate", "--policies", "greedy", "--seeds", "2", "--steps", "3", "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    assert "does not randomise" in capsys.readouterr().out


def test_bad_inputs_fail_clearly(tmp_path, capsys):
    assert main(["evaluate", "--policies", "greedy,nope", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["evaluate", "--env-kwargs", "horizn=3", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "horizn" in capsys.readouterr().err
    assert main(["evaluate", "--policies", "ergodic-clarity:mods=3", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "mods" in capsys.readouterr().err
    for flag in ("--metrics", "--metric"):
        assert main(["evaluate", "--seeds", "1", "--steps", "2", flag, "nosuch", "--out", str(tmp_path), "--no-progress"]) == 2
        assert "nosuch" in capsys.readouterr().err
    with pytest.raises(ValueError, match="key=value"):
        parse_assignments(["horizon"])
    with pytest.raises(ValueError, match="max_steps"):
        evaluate("ClarityCoverage-v0", ["greedy"], [0], max_steps=0, progress=False)


def test_metrics_match_the_env_and_runs_are_reproducible():
    kw = {"start": "random", "grid_shape": (16, 16)}
    a = evaluate("ClarityCoverage-v0", ["ergodic-clarity"], [4, 5], kw, max_steps=12, progress=False)
    b = evaluate("ClarityCoverage-v0", ["ergodic-clarity"], [4, 5], kw, max_steps=12, progress=False)
    for ra, rb in zip(a.runs, b.runs):
        for k in ra.metrics:
            assert np.array_equal(ra.metrics[k], rb.metrics[k])
    r = a.runs[0]
    assert r.metrics["t"][-1] == pytest.approx(1.2)
    # the return is the decrease of the mean deficit (the coverage env's reward)
    assert r.metrics["return"][-1] == pytest.approx(r.metrics["mean_deficit"][0] - r.metrics["mean_deficit"][-1])
    row = summary_rows(a)[0]
    vals = a.stacked("ergodic-clarity", "mean_error")
    assert row["mean_error_final"][0] == pytest.approx(vals[:, -1].mean())
    assert row["mean_error_avg"][0] == pytest.approx(vals[:, 1:].mean())


def test_vector_mode_runs_the_same_episodes():
    """All seeds at once in the native vector env, the policies predicting on the batch, give the same
    curves as one env per seed (to float rounding: the batched clarity update sums in another order)."""
    kw = {"start": "random", "grid_shape": (20, 20)}
    specs = ["greedy", "ergodic-uniform", "ergodic-clarity"]
    a = evaluate("ClarityCoverage-v0", specs, [0, 1, 2], kw, max_steps=60, progress=False)
    b = evaluate("ClarityCoverage-v0", specs, [0, 1, 2], kw, max_steps=60, progress=False, vector=True)
    assert [(r.policy, r.seed, r.steps) for r in a.runs] == [(r.policy, r.seed, r.steps) for r in b.runs]
    for ra, rb in zip(a.runs, b.runs):
        for k in ("mean_error", "mean_deficit", "t", "return"):
            np.testing.assert_allclose(ra.metrics[k], rb.metrics[k], atol=1e-5)
    # early termination inside a batch: every env ends at its first step
    c = evaluate("ClarityCoverage-v0", ["greedy"], [0, 1], {"target": "uniform", "target_kwargs": {"level": 0.05}},
                 progress=False, vector=True)
    assert [(r.steps, r.terminated) for r in c.runs] == [(1, True), (1, True)]


def test_early_episode_ends_are_padded_with_their_last_value():
    # every cell already meets a target of 0.05 (q0 = 0.1): the episode terminates at its first step
    res = evaluate("ClarityCoverage-v0", ["greedy"], [0], {"target": "uniform", "target_kwargs": {"level": 0.05}},
                   progress=False)
    r = res.runs[0]
    assert r.terminated and r.steps == 1
    assert res.stacked("greedy", "mean_error").shape == (1, 2)


class _Interrupting(Policy):
    """Raises KeyboardInterrupt on its 5th call, as Ctrl-C would."""

    calls = 0

    def act(self, observation, state, deterministic=True):
        type(self).calls += 1
        if type(self).calls == 5:
            raise KeyboardInterrupt
        return np.zeros((len(observation["state"]), 2)), state


def _registered(name, cls, **counters):
    """Register ``cls`` as policy ``name`` (its class counters reset) for one test."""
    for k, v in counters.items():
        setattr(cls, k, v)
    register_policy(name, lambda env, arg=None, **kw: cls.from_env(env))
    yield name
    POLICIES.pop(name)


@pytest.fixture
def interrupting_policy():
    yield from _registered("test-interrupt", _Interrupting, calls=0)


def test_ctrl_c_keeps_finished_runs(interrupting_policy):
    res = evaluate("ClarityCoverage-v0", ["greedy", interrupting_policy], [0, 1], max_steps=3, progress=False)
    assert res.interrupted
    assert [r.policy for r in res.runs] == ["greedy", "greedy", interrupting_policy]
    assert [s["policy"] for s in summary_rows(res)] == ["greedy", interrupting_policy]


def test_student_t_quantiles_and_ci():
    stats = pytest.importorskip("scipy.stats")
    for df in [1, 2, 5, 10, 29, 30, 31, 40, 100, 1000]:
        assert student_t_975(df) == pytest.approx(stats.t.ppf(0.975, df), abs=2e-4)
    m, h = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5 and h == pytest.approx(stats.t.ppf(0.975, 3) * np.std([1, 2, 3, 4], ddof=1) / 2, rel=1e-4)
    assert mean_ci([7.0]) == (7.0, 0.0)


def test_policy_spec_splitting():
    assert split_policy_specs("greedy,ergodic-clarity:modes=10,refresh=5, ppo:runs/a.zip") == [
        "greedy",
        "ergodic-clarity:modes=10,refresh=5",
        "ppo:runs/a.zip",
    ]
    with pytest.raises(ValueError):
        split_policy_specs(" , ")


class _Crashing(Policy):
    """Raises on the first step of its ``crash_at``-th episode (``reset`` is called before each)."""

    crash_at, episodes = 2, 0

    def reset(self):
        super().reset()
        type(self).episodes += 1

    def act(self, observation, state, deterministic=True):
        if type(self).episodes == self.crash_at:
            raise RuntimeError("policy bug")
        return np.zeros((len(observation["state"]), 2)), state


@pytest.fixture
def crashing_policy():
    yield from _registered("test-crash", _Crashing, episodes=0)


def test_a_crash_keeps_the_finished_runs_in_the_csv(tmp_path, capsys, crashing_policy):
    out = tmp_path / "ev"
    with pytest.raises(RuntimeError, match="policy bug"):
        main(["evaluate", "--policies", f"greedy,{crashing_policy}", "--seeds", "3", "--steps", "4", "--out", str(out),
              "--no-progress"])
    assert "4 finished runs kept in" in capsys.readouterr().err
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(p, s) for p, s in dict.fromkeys((r["policy"], r["seed"]) for r in rows)] == [
        ("greedy", "0"), ("greedy", "1"), ("greedy", "2"), (crashing_policy, "0")]
    assert len(rows) == 4 * 5


def test_the_csv_is_the_same_written_run_by_run(tmp_path):
    from clarity_gym.evaluation import CsvWriter, write_csv

    seen = tmp_path / "live.csv"
    with CsvWriter(seen) as w:
        res = evaluate("ClarityCoverage-v0", ["greedy", "ergodic-uniform"], [0, 1], {"start": "random"}, max_steps=3,
                       progress=False, on_run=w.add)
        assert w.runs == 4
    assert seen.read_text() == write_csv(res, tmp_path / "after.csv").read_text()


def _paired_result(a, b):
    """An evaluation of policies ``a`` and ``b`` whose per-seed time averages of ``m`` are the given values."""
    from clarity_gym.evaluation import EvaluationResult, RunRecord

    res = EvaluationResult("X-v0", ["a", "b"], list(range(len(a))), {})
    for name, vals in (("a", a), ("b", b)):
        res.runs += [RunRecord(name, s, {"m": np.array([0.0, v])}, 1, False, 0.0) for s, v in enumerate(vals)]
    return res


def test_relative_change_carries_the_baselines_spread():
    """``relative_%`` is ``mean(a) / mean(b) - 1`` with the delta-method CI computed here independently; it is
    wider than dividing the difference's CI by a fixed mean(b), and covers the true ratio at about 95%
    where the fixed-denominator interval does not (the baseline noisy, the difference not)."""
    from clarity_gym.evaluation import paired_differences

    n, true = 20, -0.2

    def sample(rng):
        b = rng.normal(1.0, 0.3, n)
        return b + rng.normal(true, 0.02, n), b  # mean(a) / mean(b) - 1 -> true

    a, b = sample(np.random.default_rng(0))
    row = paired_differences(_paired_result(a, b), "a", "m")[0]
    d = a - b
    r = d.mean() / b.mean()
    var = (d.var(ddof=1) / b.mean() ** 2 - 2 * d.mean() * np.cov(d, b)[0, 1] / b.mean() ** 3
           + d.mean() ** 2 * b.var(ddof=1) / b.mean() ** 4) / n
    half = student_t_975(n - 1) * np.sqrt(var)
    assert row["relative_%"] == pytest.approx((100 * r, 100 * half), rel=1e-9)
    fixed = mean_ci(d)[1] / b.mean()
    assert half > 2 * fixed
    rng = np.random.default_rng(1)
    cover = fixed_cover = 0
    reps = 400
    for _ in range(reps):
        a, b = sample(rng)
        rel, h = paired_differences(_paired_result(a, b), "a", "m")[0]["relative_%"]
        cover += abs(rel / 100 - true) <= h / 100
        fixed_cover += abs(rel / 100 - true) <= mean_ci(a - b)[1] / b.mean()
    assert 0.91 <= cover / reps <= 0.99
    assert fixed_cover / reps < 0.8


def test_evaluate_defaults_to_the_tasks_own_baselines():
    from agents import POLICIES
    from clarity_gym.commands.evaluate import default_policies

    assert default_policies("ClarityCoverage-v0") == default_policies("ClarityFieldDecay-v0") == "greedy,ergodic-uniform,ergodic-clarity"
    assert default_policies("ClarityCoverageTeamDecay-v0").split(",")[0] == "team-greedy"
    assert default_policies("ClarityLanding-v0") == "landing-nominal,cbf-qp"
    assert default_policies("ClarityPerceiveDubins-v0") == "hjb,fly-and-stay"
    for env_id in clarity_gym.ENV_IDS:
        assert all(spec in POLICIES for spec in default_policies(env_id).split(","))
