"""``clarity-gym dataset`` and :mod:`clarity_gym.datasets`: policies' episodes written as a Minari dataset
that ``minari.load_dataset`` reads back whole (episodes, actions, rewards, infos, seeds, metadata) and whose
``recover_environment()`` makes the same env. Skipped where Minari is not installed (the ``dataset`` extra),
except the check that the command then says how to install it."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from _stopping import child_env, signal_and_wait

import clarity_gym
from clarity_gym.cli import main

ENV = "ClarityCoverageDecay-v0"
SHORT = {"horizon": 3.0}  # 30 steps


@pytest.fixture
def minari(tmp_path, monkeypatch):
    """Minari, with its data sets in a temporary folder."""
    module = pytest.importorskip("minari")
    pytest.importorskip("pyarrow")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return module


def _run(capsys, *argv):
    rc = main(["dataset", *argv, "--no-progress"])
    out, err = capsys.readouterr()
    return rc, out, err


def _replay(spec, env_id, seed, env_kwargs, max_steps=None):
    """The episode a fresh policy plays: its actions (as the action space holds them), rewards, the episode."""
    from agents import make_policy
    from clarity_gym.evaluation import rollout

    env = gym.make(env_id, **env_kwargs)
    actions = []
    ep = rollout(make_policy(spec, env), env, seed, max_steps=max_steps, observations=True,
                 callback=lambda obs, a: actions.append(np.asarray(a, dtype=env.action_space.dtype)))
    env.close()
    return np.stack(actions), ep


def test_episodes_metadata_and_env_round_trip(minari, capsys):
    rc, out, err = _run(capsys, "--env", ENV, "--policies", "greedy,ergodic-uniform", "--episodes", "2",
                        "--seed", "3", "--out", "tests/decay-baselines-v0", "--env-kwargs", "horizon=3.0")
    assert rc == 0, err
    assert "wrote Minari dataset tests/decay-baselines-v0: 4 episodes" in out
    ds = minari.load_dataset("tests/decay-baselines-v0")
    assert ds.total_episodes == 4 and ds.total_steps == 4 * 30
    episodes = list(ds.iterate_episodes())
    labels = list(ds.storage.get_episode_metadata(range(4)))
    assert [(m["policy"], m["seed"]) for m in labels] == [("greedy", 3), ("greedy", 4), ("ergodic-uniform", 3),
                                                          ("ergodic-uniform", 4)]
    for e, m in zip(episodes, labels):
        actions, ep = _replay(m["policy"], ENV, m["seed"], SHORT)
        np.testing.assert_array_equal(e.actions, actions)  # what the policy did
        assert e.rewards.sum() == pytest.approx(ep.episode_return, abs=1e-12)
        assert len(e.rewards) == 30 and e.truncations[-1] and not e.truncations[:-1].any()
        assert not e.terminations.any()
        assert set(e.observations) == {"clarity", "state", "target"}  # the Dict observation, per key
        assert e.observations["clarity"].shape == (31, 1024)
        np.testing.assert_array_equal(e.observations["state"][-1], ep.observations[-1]["state"])
        assert e.infos["t"].shape == (31,) and e.infos["t"][-1] == pytest.approx(3.0)
        np.testing.assert_allclose(e.infos["mean_deficit"], ep.info["mean_deficit"])

    meta = ds.storage.metadata
    assert meta["algorithm_name"] == "greedy,ergodic-uniform"
    assert meta["requirements"] == [f"clarity-gym=={clarity_gym.__version__}"]
    ours = meta["clarity_gym"]
    assert ours["version"] == clarity_gym.__version__ and ours["versions"]["gymnasium"] == gym.__version__
    assert ours["policies"] == ["greedy", "ergodic-uniform"] and ours["seeds"] == [3, 4]
    assert ours["env_id"] == ENV and ours["env_kwargs"] == SHORT
    assert ours["status"] == "finished" and ours["episodes"] == 4

    env = ds.recover_environment()
    assert env.spec.id == ENV
    assert env.unwrapped.config == gym.make(ENV, **SHORT).unwrapped.config
    assert env.observation_space == ds.observation_space and env.action_space == ds.action_space


def test_team_actions_and_a_cut_episode(minari, capsys):
    rc, out, err = _run(capsys, "--env", "ClarityCoverageTeamDecay-v0", "--policies", "team-greedy", "--episodes", "1",
                        "--steps", "5", "--out", "team-v2")
    assert rc == 0, err
    (e,) = minari.load_dataset("team-v2").iterate_episodes()
    actions, _ = _replay("team-greedy", "ClarityCoverageTeamDecay-v0", 0, {}, max_steps=5)
    assert e.actions.shape == (5, 4, 2)
    np.testing.assert_array_equal(e.actions, actions)
    assert e.truncations[-1] and not e.terminations.any()  # cut by --steps: truncated
    assert "sensing_gain_robot_0" in e.infos


def test_the_policies_default_to_the_tasks_baselines(minari, capsys):
    rc, out, err = _run(capsys, "--env", "ClarityLanding-v0", "--episodes", "1", "--steps", "3", "--out", "landing-v0")
    assert rc == 0, err
    meta = minari.load_dataset("landing-v0").storage.metadata["clarity_gym"]
    assert meta["policies"] == ["landing-nominal", "cbf-qp"]


def test_a_stop_keeps_the_finished_episodes(minari):
    from agents import make_policy
    from clarity_gym.datasets import record_dataset

    def stop_after_first(label, episode):
        raise KeyboardInterrupt

    result = record_dataset("stopped-v0", ENV, {"greedy": lambda env: make_policy("greedy", env)}, 3,
                            env_kwargs=SHORT, progress=False, on_episode=stop_after_first)
    assert result.interrupted and result.episodes == 1
    ds = minari.load_dataset("stopped-v0")
    assert ds.total_episodes == 1 and ds.storage.metadata["clarity_gym"]["status"] == "stopped"


def test_an_error_mid_run_marks_the_dataset_failed(minari):
    from agents import make_policy
    from clarity_gym.datasets import record_dataset

    def fail_after_first(label, episode):
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        record_dataset("failed-v0", ENV, {"greedy": make_policy("greedy", gym.make(ENV, **SHORT))}, 3,
                       env_kwargs=SHORT, max_steps=2, progress=False, on_episode=fail_after_first)
    ds = minari.load_dataset("failed-v0")
    assert ds.total_episodes == 1 and ds.storage.metadata["clarity_gym"]["status"] == "failed"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_the_command_with_the_finished_episodes_kept(minari, tmp_path, sig):
    run = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
           "from clarity_gym.cli import main; sys.exit(main(sys.argv[1:]))")
    argv = ["dataset", "--env", ENV, "--policies", "greedy", "--episodes", "100000", "--steps", "3",
            "--out", "signal-v0", "--no-progress"]
    meta = Path(os.environ["MINARI_DATASETS_PATH"]) / "signal-v0" / "data" / "metadata.json"
    proc = subprocess.Popen([sys.executable, "-c", run, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=child_env(), cwd=Path(__file__).resolve().parents[1])
    try:
        deadline = time.monotonic() + 180
        while True:  # at least one episode written
            try:
                if json.loads(meta.read_text()).get("clarity_gym", {}).get("episodes", 0) >= 1:
                    break
            except (OSError, ValueError):
                pass
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no episode written within 180 s"
            time.sleep(0.1)
        _, stderr = signal_and_wait(proc, sig)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = [line for line in stderr.splitlines() if line.strip()]
    says = "terminated (SIGTERM)" if sig == signal.SIGTERM else "interrupted"
    assert proc.returncode == 128 + sig and len(err) == 1 and err[0].startswith(says), stderr
    ds = minari.load_dataset("signal-v0")
    ours = ds.storage.metadata["clarity_gym"]
    assert ours["status"] == "stopped" and ds.total_episodes == ours["episodes"] >= 1
    assert ds.total_steps == 3 * ds.total_episodes and len(list(ds.iterate_episodes())) == ds.total_episodes


@pytest.mark.parametrize("argv, message", [
    (["--env", "Nope-v0"], "--env: unknown env id 'Nope-v0'"),
    (["--out", "decay"], "--out 'decay' is not a Minari dataset id"),
    (["--out", "my data-v0"], "is not a Minari dataset id"),
    (["--out", "ns//decay-v0"], "is not a Minari dataset id"),
    (["--out", "ns/decay-vX"], "is not a Minari dataset id"),
    (["--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["--episodes", "-2"], "--episodes must be >= 1, got -2"),
    (["--seed", "-1"], "--seed must be >= 0"),
    (["--steps", "0"], "--steps must be >= 1"),
    (["--policies", "nope"], "unknown policies ['nope']"),
    (["--policies", "greedy,greedy"], "names a policy twice"),
    (["--policies", "landing-nominal"], "landing-nominal needs a ClarityLanding env"),
    (["--env-kwargs", "colour=1"], "unexpected keyword argument 'colour'"),
])
def test_bad_input_is_one_error_line(minari, capsys, tmp_path, argv, message):
    args = {"--env": ENV, "--policies": "greedy", "--episodes": "1", "--out": "bad-v0"}
    rest = []
    for flag, value in zip(argv[::2], argv[1::2]):
        if flag in args:
            args[flag] = value
        else:
            rest += [flag, value]
    rc, out, err = _run(capsys, *[x for kv in args.items() for x in kv], *rest)
    assert rc == 2
    assert err.startswith("error: ") and err.count("\n") == 1 and message in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "minari" / "bad-v0").exists()


def test_an_existing_dataset_is_not_overwritten(minari, capsys):
    argv = ["--env", ENV, "--policies", "greedy", "--episodes", "1", "--out", "once-v0", "--steps", "2"]
    assert _run(capsys, *argv)[0] == 0
    rc, _, err = _run(capsys, *argv)
    assert rc == 2 and err.startswith("error: --out: a Minari dataset 'once-v0' already exists") and err.count("\n") == 1


def test_without_minari_the_command_says_how_to_install_it(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari raises ImportError
    rc, _, err = _run(capsys, "--env", ENV, "--policies", "greedy", "--episodes", "1", "--out", "x-v0")
    assert rc == 2 and err.count("\n") == 1
    assert "needs minari and pyarrow" in err and "clarity-gym[dataset]" in err
