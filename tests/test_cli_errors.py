"""The command line fails early: every argument and output path is checked before any episode, solve or
training step runs, and a bad one is a single ``error:`` line with exit status 2 (no traceback)."""

from __future__ import annotations

import os
import sys

import pytest

from clarity_gym.cli import main


def _fails(capsys, argv, *named):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for word in named:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def no_episodes(monkeypatch):
    """Any env step or oracle solve fails the test: the checks must come first."""
    import clarity_gym.oracle as oracle
    from clarity_gym.evaluation import runner

    def boom(*a, **k):
        raise AssertionError("an episode or solve ran before the arguments were checked")

    monkeypatch.setattr(runner, "_single", boom)
    monkeypatch.setattr(runner, "_vector_batch", boom)
    monkeypatch.setattr(oracle, "solve_task", boom)


def test_evaluate_checks_everything_before_any_episode(tmp_path, capsys, no_episodes):
    out = ["--out", str(tmp_path / "o"), "--no-progress", "--seeds", "1", "--steps", "2"]
    _fails(capsys, ["evaluate", "--paired", "TYPO", *out], "--paired", "TYPO")
    _fails(capsys, ["evaluate", "--env", "Foo-v0", *out], "Foo-v0")
    _fails(capsys, ["evaluate", "--seed-start", "-5", *out], "--seed-start", "-5")
    _fails(capsys, ["evaluate", "--policies", "", *out], "--policies")
    _fails(capsys, ["evaluate", "--policies", " , ", *out], "--policies")
    _fails(capsys, ["evaluate", "--steps", "0", "--out", str(tmp_path / "o")], "--steps")
    _fails(capsys, ["evaluate", "--metrics", "nosuch", *out], "nosuch")
    _fails(capsys, ["evaluate", "--metric", "nosuch", *out], "nosuch")
    _fails(capsys, ["evaluate", "--paired", "greedy", "--paired-metric", "nosuch", *out], "nosuch")
    _fails(capsys, ["evaluate", "--policies", "greedy:cap=nan", *out], "cap")
    afile = tmp_path / "afile"
    afile.write_text("x")
    _fails(capsys, ["evaluate", "--out", str(afile), "--no-progress"], "--out", str(afile))
    _fails(capsys, ["evaluate", "--out", str(afile / "sub"), "--no-progress"], "--out")
    assert afile.read_text() == "x"


def test_an_unwritable_out_is_refused_before_any_episode(tmp_path, capsys, no_episodes, monkeypatch):
    import tempfile

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "TemporaryFile", denied)
    _fails(capsys, ["evaluate", "--out", str(tmp_path / "o"), "--no-progress"], "--out", "Permission denied")
    _fails(capsys, ["perceive", "--out", str(tmp_path / "p"), "--no-progress"], "--out")
    _fails(capsys, ["demo", "--out", str(tmp_path / "d")], "--out")


@pytest.mark.skipif(sys.platform == "win32" or os.geteuid() == 0, reason="root writes to read-only folders")
def test_a_read_only_out_is_refused(tmp_path, capsys, no_episodes):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    _fails(capsys, ["evaluate", "--out", str(ro), "--no-progress"], "--out")


def test_perceive_checks_before_solving(tmp_path, capsys, no_episodes):
    out = ["--out", str(tmp_path / "p"), "--no-progress", "--no-cache"]
    _fails(capsys, ["perceive", "--beam", "-1", *out], "--beam", "-1")
    _fails(capsys, ["perceive", "--turn-steps", "0", *out], "--turn-steps")
    _fails(capsys, ["perceive", "--grid", "10xa", *out], "--grid")
    afile = tmp_path / "afile"
    afile.write_text("x")
    _fails(capsys, ["perceive", "--out", str(afile), "--no-progress"], "--out")


def test_demo_and_train_name_bad_input(tmp_path, capsys, no_episodes):
    _fails(capsys, ["demo", "--env", "Foo-v0", "--out", str(tmp_path)], "Foo-v0")
    _fails(capsys, ["demo", "--seed", "-1", "--out", str(tmp_path)], "--seed", "-1")
    missing = tmp_path / "missing.toml"
    _fails(capsys, ["train", "--hyperparams", str(missing), "--out", str(tmp_path / "t"), "--no-progress"], "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[ppo.default\n")
    _fails(capsys, ["train", "--hyperparams", str(bad), "--out", str(tmp_path / "t"), "--no-progress"], "bad.toml")
    _fails(capsys, ["train", "--seed", "-1", "--out", str(tmp_path / "t"), "--no-progress"], "--seed")
    for every in ("-5", "3"):  # negative; fewer env steps than one vector step of the 64 envs
        _fails(capsys, ["train", "--checkpoint-every", every, "--out", str(tmp_path / "t"), "--no-progress"],
               "--checkpoint-every", every)
    afile = tmp_path / "afile"
    afile.write_text("x")
    _fails(capsys, ["train", "--out", str(afile), "--no-progress"], "--out")
    assert not (tmp_path / "t").exists()


def test_the_seed_note_suggests_only_keys_the_env_has(tmp_path, capsys):
    assert main(["evaluate", "--env", "ClarityPerceive-v0", "--policies", "test-zero", "--seeds", "2", "--steps", "2",
                 "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "does not randomise" in out and "start=random" in out and "target=random" not in out
    assert main(["evaluate", "--policies", "test-zero", "--seeds", "2", "--steps", "2", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "start=random" in out and "target=random" in out


@pytest.fixture(autouse=True)
def zero_policy():
    import numpy as np

    from agents import POLICIES, Policy, register_policy

    class Zero(Policy):
        def act(self, observation, state, deterministic=True):
            first = next(iter(observation.values())) if isinstance(observation, dict) else observation
            return np.zeros((len(first), *self.action_space.shape)), state

    register_policy("test-zero", lambda env, arg=None, **kw: Zero.from_env(env))
    yield
    POLICIES.pop("test-zero")


def test_run_counts_are_checked_before_anything_is_allocated(tmp_path, capsys, no_episodes, monkeypatch):
    """A huge --seeds or sweep is refused, naming the count and the limit, before the seeds or cells are made."""
    from clarity_gym.evaluation import sweep as sweep_mod

    def boom(*a, **k):
        raise AssertionError("a cell was built before the sweep's size was checked")

    monkeypatch.setattr(sweep_mod, "_full_config", boom)
    out = ["--out", str(tmp_path / "o"), "--no-progress"]
    line = _fails(capsys, ["evaluate", "--policies", "greedy", "--seeds", str(10**12), *out], str(10**12),
                  "--max-runs", "100000")
    assert "1 policies" in line
    _fails(capsys, ["evaluate", "--policies", "greedy,ergodic-uniform", "--seeds", "3", "--max-runs", "5", *out],
           "6 runs", "5")
    _fails(capsys, ["evaluate", "--max-runs", "0", *out], "--max-runs", "0")
    spec = tmp_path / "s.toml"
    spec.write_text(f'env = "ClarityCoverageDecay-v0"\npolicies = ["greedy"]\nseeds = {10**12}\n')
    _fails(capsys, ["sweep", str(spec), *out], str(10**12), "seeds", "--max-runs")
    values = "[" + ", ".join(str(0.01 * (i + 1)) for i in range(10)) + "]"
    spec.write_text('env = "ClarityCoverageDecay-v0"\npolicies = ["greedy"]\nseeds = 1\n[sweep]\n'
                    + "".join(f"{k} = {values}\n" for k in ("R", "Q", "horizon", "dt", "cap", "a", "b")))
    _fails(capsys, ["sweep", str(spec), *out], "10000000 cells", "--max-runs")
    spec.write_text('env = "ClarityCoverageDecay-v0"\nmode = "random"\nsamples = 1000000000\nseeds = 1\n'
                    '[policies]\ngreedy = {}\n"ergodic-clarity" = { modes = [3, 4, 5] }\n')
    _fails(capsys, ["sweep", str(spec), *out], "4000000000 cells", "--max-runs")


def test_a_config_error_is_one_short_line(tmp_path, capsys):
    out = ["--out", str(tmp_path / "o"), "--no-progress", "--seeds", "1", "--steps", "2"]
    line = _fails(capsys, ["evaluate", "--env-kwargs", "foo=1", *out], "'foo'", "not a config key")
    assert "environment creator" not in line and "kwargs (" not in line


@pytest.mark.parametrize("env_id, spec", [
    ("ClarityLanding-v0", "greedy"),
    ("ClarityPerceive-v0", "ergodic-clarity"),
    ("ClarityCoverageTeam-v0", "ergodic-uniform"),
    ("ClarityCoverage-v0", "hjb"),
    ("ClarityLanding-v0", "fly-and-stay"),
    ("ClarityCoverage-v0", "team-greedy"),
    ("ClarityCoverage-v0", "cbf-qp"),
    ("ClarityCoverage-v0", "team-ppo:agents/models/ppo_team_decay.safetensors"),
    ("ClarityCoverageDecay-v0", "ppo:agents/models/ppo_team_decay.safetensors"),
    ("ClarityCoverage-v0", "ppo:agents/models/ppo_landing.safetensors"),
])
def test_a_policy_on_the_wrong_task_is_one_short_line(tmp_path, capsys, env_id, spec):
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = spec.replace("agents/models/", f"{root}/agents/models/")
    out = ["--out", str(tmp_path / "o"), "--no-progress", "--seeds", "1", "--steps", "2"]
    line = _fails(capsys, ["evaluate", "--env", env_id, "--policies", spec, *out], spec.partition(":")[0])
    assert len(line) < 250 and "Config(" not in line, line


def test_a_refused_command_leaves_no_out_folder(tmp_path, capsys, no_episodes):
    """--out is checked, not made, until every check has passed: a later bad option leaves nothing behind."""
    out = tmp_path / "new" / "run"
    _fails(capsys, ["demo", "--out", str(out), "--fps", "0"], "--fps")
    _fails(capsys, ["demo", "--out", str(out), "--record", str(tmp_path / "x.txt")], "--record")
    _fails(capsys, ["demo", "--out", str(out), "--policy", "nosuch"], "nosuch")
    afile = tmp_path / "afile"
    afile.write_text("x")
    _fails(capsys, ["train", "--algo", "dagger", "--env", "ClarityCoverageTeamDecay-v0", "--out", str(out),
                    "--save-to", str(afile / "m.safetensors"), "--no-progress"], "--save-to")
    assert not (tmp_path / "new").exists()
