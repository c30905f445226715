"""The team scripts run end to end on tiny settings: scripts/team_scaling.py and scripts/bench_team.py."""

import importlib.util
import sys
from pathlib import Path

import numpy as np

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_team_scaling_writes_its_table_csv_and_plot(tmp_path, capsys):
    mod = _load("team_scaling")
    rc = mod.main(["--maps", "decay", "--robots", "1", "2", "--seeds", "2", "--policies", "team-greedy", "team-lloyd",
                   "--no-progress", "--out", str(tmp_path)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "| 2 | team-lloyd |" in out and "Best baseline" in out
    for f in ("scaling.csv", "scaling.md", "scaling.png"):
        assert (tmp_path / f).stat().st_size > 0


def test_team_scaling_measures():
    mod = _load("team_scaling")
    t = np.arange(6) * 0.1
    avg, t95 = mod.episode_measures(t, np.array([0.5, 0.4, 0.2, 0.0, 0.0, 0.0]), np.array([0, 0.5, 0.9, 0.96, 1, 1]), 1.0)
    assert t95 == t[3]
    assert avg == (0.4 + 0.2) / 10  # padded to the horizon with the last deficit, 0
    a, b = mod.power_fit([1, 2, 4], [80.0, 40.0, 20.0])
    assert abs(b + 1) < 1e-12 and abs(a - 80) < 1e-9


def test_bench_team_prints_both_targets(tmp_path, capsys):
    mod = _load("bench_team")
    mod.main(["--ids", "ClarityCoverageTeamDecay-v0", "--n", "64", "--seconds", "0.02", "--repeats", "1",
              "--out", str(tmp_path / "b.csv")])
    out = capsys.readouterr().out
    assert "1e8 cell-updates/s" in out and "per robot-step" in out
    assert (tmp_path / "b.csv").exists()


def test_team_bound_is_below_every_step_of_real_episodes():
    """The relaxation's per-step minimum never exceeds the mean deficit a policy reaches at that step
    (Lloyd, and random actions), and the disk capacity bounds the centres any footprint covers."""
    import gymnasium as gym

    from agents import make_policy
    from clarity_gym.evaluation import rollout

    mod = _load("team_bound")
    rng = np.random.default_rng(0)
    spacing = (1 / 32, 1 / 32)
    K = mod.disk_capacity(0.1, spacing)
    centres = (np.stack(np.meshgrid(np.arange(40), np.arange(40), indexing="ij"), -1).reshape(-1, 2) + 0.5) / 32
    counts = [((centres - p) ** 2).sum(1) <= 0.01 for p in rng.uniform(0.3, 0.9, (2000, 2))]
    assert max(c.sum() for c in counts) <= K <= 40
    env = gym.make("ClarityCoverageTeamDecay-v0")
    lloyd = make_policy("team-lloyd", env)

    class Random:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return rng.uniform(-1, 1, (4, 2)), state

    for seed in (3, 11):
        bound = mod.step_bounds(env, seed)
        assert bound.shape == (100,) and np.all(bound >= 0)
        for policy in (lloyd, Random()):
            ep = rollout(policy, env, seed, info=["mean_deficit"])
            assert np.all(bound <= ep.info["mean_deficit"][1:] + 1e-12)
        assert bound[-1] < bound[0]
