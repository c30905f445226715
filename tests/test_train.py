"""SB3 training smoke tests: train a few thousand steps, save, load as a policy, evaluate through the CLI;
the loaded model acts exactly as the trained one; task mismatches are refused by name; checkpoints, step
rounding and SIGTERM."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from _stopping import child_env, signal_and_wait

import clarity_gym  # noqa: F401
from agents import make_policy
from clarity_gym.cli import main
from clarity_gym.envs.coverage import CoverageModel
from clarity_gym.envs.coverage import ego_from_dict
from clarity_gym.training import load_hyperparams, train

SMALL = {"n_envs": 8, "n_steps": 128, "batch_size": 256, "n_epochs": 2, "policy_kwargs": {"net_arch": [32, 32]}}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    return train("ClarityCoverageDecay-v0", "ppo", 2048, seed=3, out_dir=out, hyperparams=SMALL, progress=False)


def test_train_writes_model_logs_checkpoints(trained):
    assert trained.model_path.exists() and trained.steps == 2048 and not trained.interrupted
    assert trained.policy_path == trained.out_dir / "model.safetensors" and trained.policy_path.exists()
    assert (trained.out_dir / "progress.csv").exists()
    assert list(trained.out_dir.glob("events.out.tfevents.*"))  # TensorBoard logs (tensorboard is a test extra)
    info = json.loads((trained.out_dir / "train.json").read_text())
    assert info["env_id"] == "ClarityCoverageDecay-v0" and info["env_kwargs"] == {"obs_type": "ego"}
    assert info["n_envs"] == 8 and info["seed"] == 3
    assert trained.model.clarity_env_kwargs == {"obs_type": "ego"}


def test_loaded_policy_acts_like_the_trained_model(trained):
    env = gym.make("ClarityCoverageDecay-v0", obs_type="ego")
    policy = make_policy(f"ppo:{trained.policy_path}", env)
    trusted = make_policy(f"ppo:{trained.model_path},trust=1", env)  # SB3's own zip, trusted
    with pytest.raises(ValueError, match="pickled.*trust=1"):
        make_policy(f"ppo:{trained.model_path}", env)
    obs, _ = env.reset(seed=11)
    for _ in range(25):
        want, _ = trained.model.predict(obs, deterministic=True)
        got, _ = policy.predict(obs, deterministic=True)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(trusted.predict(obs)[0], want)
        obs, *_ = env.step(got)


def test_ego_model_runs_from_the_dict_observation(trained):
    """In the baselines' env (obs_type='dict') the policy feeds the model the equivalent ego observation."""
    dict_env = gym.make("ClarityCoverageDecay-v0")
    ego_env = gym.make("ClarityCoverageDecay-v0", obs_type="ego")
    policy = make_policy(f"ppo:{trained.policy_path}", dict_env)
    od, _ = dict_env.reset(seed=5)
    oe, _ = ego_env.reset(seed=5)
    for _ in range(20):
        got, _ = policy.predict(od)
        want, _ = trained.model.predict(oe, deterministic=True)
        np.testing.assert_allclose(got, want, atol=1e-5)
        od, *_ = dict_env.step(got)
        oe, *_ = ego_env.step(got)
    # batched predict agrees row by row
    model = CoverageModel(ego_env.unwrapped.config)
    batch = {k: np.stack([v, v]) for k, v in od.items()}
    acts, _ = policy.predict(batch)
    assert acts.shape == (2, 2)
    np.testing.assert_allclose(acts[0], trained.model.predict({k: v[0] for k, v in ego_from_dict(model, batch).items()}, deterministic=True)[0], atol=1e-6)


def test_model_with_its_own_pooling_runs_in_any_coverage_observation(tmp_path):
    """A model trained with ``ego_pool=(8, 8)`` runs in the default env (dict or ego with 16 x 16 blocks):
    the policy builds the model's own ego observation from the dict one; the task itself must match."""
    run = train("ClarityCoverageDecay-v0", "ppo", 1024, seed=2, out_dir=tmp_path, hyperparams=SMALL, progress=False,
                env_kwargs={"ego_pool": (8, 8)})
    assert run.model.observation_space["global_deficit"].shape == (64,)
    own = gym.make("ClarityCoverageDecay-v0", obs_type="ego", ego_pool=(8, 8))
    dict_env = gym.make("ClarityCoverageDecay-v0")
    policy = make_policy(f"ppo:{run.policy_path}", dict_env)
    od, _ = dict_env.reset(seed=4)
    oe, _ = own.reset(seed=4)
    for _ in range(10):
        got, _ = policy.predict(od)
        np.testing.assert_allclose(got, run.model.predict(oe, deterministic=True)[0], atol=1e-5)
        od, *_ = dict_env.step(got)
        oe, *_ = own.step(got)
    with pytest.raises(ValueError, match="observation space"):  # ego with other blocks cannot be converted
        make_policy(f"ppo:{run.policy_path}", gym.make("ClarityCoverageDecay-v0", obs_type="ego"))


def test_policy_refuses_another_task(trained):
    env = gym.make("ClarityCoverageDecay-v0", Q=0.05)
    with pytest.raises(ValueError, match="'Q'|Q: env 0.05"):
        make_policy(f"ppo:{trained.policy_path}", env)
    with pytest.raises(ValueError, match="not found.*nope.zip"):
        make_policy("ppo:nope.zip", gym.make("ClarityCoverageDecay-v0"))
    with pytest.raises(ValueError, match="model path"):
        make_policy("ppo", gym.make("ClarityCoverageDecay-v0"))


def test_cli_train_then_evaluate(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(
        [
            "train", "--env", "ClarityCoverageDecay-v0", "--algo", "ppo", "--steps", "1024", "--seed", "1",
            "--out", str(out), "--no-progress", "--set", "n_envs=8", "n_steps=128", "batch_size=256", "n_epochs=1",
        ]
    )  # fmt: skip
    assert rc == 0
    assert "trained ppo on ClarityCoverageDecay-v0" in capsys.readouterr().out
    model = out / "model.safetensors"
    rc = main(
        [
            "evaluate", "--env", "ClarityCoverageDecay-v0", "--policies", f"ppo:{model},greedy", "--seeds", "3",
            "--vector", "--no-progress", "--out", str(tmp_path / "eval"), "--paired", f"ppo:{model}",
        ]
    )  # fmt: skip
    text = capsys.readouterr().out
    assert rc == 0
    assert f"ppo:{model}" in text and "greedy" in text and f"ppo:{model} - greedy" in text
    assert (tmp_path / "eval" / "metrics.csv").exists()


def test_cli_train_names_bad_input(tmp_path, capsys):
    assert main(["train", "--env", "NoSuchEnv-v0", "--steps", "10", "--out", str(tmp_path)]) == 2
    assert "NoSuchEnv-v0" in capsys.readouterr().err
    assert main(["train", "--steps", "0", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "steps" in capsys.readouterr().err
    assert main(["train", "--steps", "64", "--out", str(tmp_path), "--no-progress", "--env-kwargs", "Q=-1"]) == 2
    assert "'Q'" in capsys.readouterr().err


def test_hyperparams_table_merges_over_default():
    hp = load_hyperparams("ClarityCoverageDecay-v0", "ppo")
    assert hp["n_envs"] == 64 and hp["env_kwargs"] == {"obs_type": "ego"} and hp["normalize_reward"] is True
    other = load_hyperparams("SomethingElse-v0", "ppo")
    assert other["n_envs"] == 8 and "env_kwargs" not in other
    with pytest.raises(ValueError, match="'a2c'"):
        load_hyperparams("ClarityCoverageDecay-v0", "a2c")


@pytest.mark.parametrize("env_id, algo", [("ClarityPerceive-v0", "ppo"), ("ClarityLanding-v0", "sac")])
def test_other_envs_train_and_evaluate(tmp_path, env_id, algo, capsys):
    hp = {"n_envs": 2} if algo == "ppo" else {"learning_starts": 64, "buffer_size": 1000, "batch_size": 32}
    if algo == "ppo":
        hp.update(n_steps=64, batch_size=64, n_epochs=1)
    r = train(env_id, algo, 256, seed=0, out_dir=tmp_path / "m", hyperparams=hp, progress=False)
    env = gym.make(env_id)
    policy = make_policy(f"{algo}:{r.policy_path}", env)
    obs, _ = env.reset(seed=0)
    want, _ = r.model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(policy.predict(obs)[0], want)
    rc = main(
        ["evaluate", "--env", env_id, "--policies", f"{algo}:{r.policy_path}", "--seeds", "2", "--steps", "20",
         "--no-progress", "--out", str(tmp_path / "eval")]
    )  # fmt: skip
    assert rc == 0 and f"{algo}:{r.policy_path}" in capsys.readouterr().out


def test_export_for_acting_is_smaller_and_acts_the_same(trained, tmp_path):
    from clarity_gym.training import export_for_acting

    with pytest.raises(ValueError, match="refused"):
        export_for_acting(trained.model_path, tmp_path / "slim")
    slim = export_for_acting(trained.model_path, tmp_path / "slim.zip", trust=True)
    assert slim == tmp_path / "slim.safetensors"
    assert slim.read_bytes() == trained.policy_path.read_bytes()
    assert slim.stat().st_size < 0.6 * trained.model_path.stat().st_size
    env = gym.make("ClarityCoverageDecay-v0")
    full, small = make_policy(f"ppo:{trained.model_path},trust=1", env), make_policy(f"ppo:{slim}", env)
    obs, _ = env.reset(seed=2)
    for _ in range(15):
        a, _ = full.predict(obs)
        np.testing.assert_array_equal(small.predict(obs)[0], a)
        obs, *_ = env.step(a)


def test_results_script_pairs_models_with_baselines(trained, tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "rl_coverage_results.py"
    spec = importlib.util.spec_from_file_location("rl_coverage_results", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    result = mod.main(["--models", str(trained.policy_path), "--seeds", "3", "--no-progress", "--out", str(tmp_path)])
    table = (tmp_path / "table.md").read_text()
    assert "| mean of 1 training seeds | ergodic-uniform |" in table
    # the paired difference is the mean of per-seed differences of the time averages
    spec_ = f"ppo:{trained.policy_path}"
    d = np.mean([a.metrics["mean_deficit"][1:].mean() - b.metrics["mean_deficit"][1:].mean()
                 for a, b in zip(result.runs_of(spec_), result.runs_of("greedy"))])  # fmt: skip
    assert f"| `{spec_}` | greedy | {d:+.4f}" in table


def test_linear_schedule_and_whole_rollouts(tmp_path):
    hp = {**SMALL, "n_epochs": 1, "learning_rate": "lin_1e-3"}
    r = train("ClarityCoverageDecay-v0", "ppo", 1500, seed=0, out_dir=tmp_path, hyperparams=hp, progress=False)
    assert r.steps == 1024  # the nearest whole number of rollouts of 8 envs x 128 steps
    assert json.loads((tmp_path / "train.json").read_text())["requested_steps"] == 1500
    assert r.model.lr_schedule(0.5) == pytest.approx(5e-4)
    with pytest.raises(ValueError, match="'learning_rate'.*'fast'"):
        train("ClarityCoverageDecay-v0", "ppo", 1024, out_dir=tmp_path, hyperparams={**SMALL, "learning_rate": "fast"}, progress=False)


def test_steps_round_to_the_nearest_whole_rollout_and_say_so(tmp_path):
    lines = []
    r = train("ClarityCoverageDecay-v0", "ppo", 1600, seed=0, out_dir=tmp_path, hyperparams={**SMALL, "n_epochs": 1},
              progress=False, checkpoint_every=0, log=lines.append)
    assert r.steps == 2048  # 1600 / 1024 = 1.56 rollouts -> 2
    assert lines == ["steps: 1600 asked -> 2048 trained (2 x rollouts of 8 envs x 128 steps, rounded to the nearest, at least one)"]
    assert not (tmp_path / "checkpoints").exists()  # checkpoint_every=0: none
    from clarity_gym.training import whole_units

    assert [whole_units(n, 1024) for n in (1, 511, 512, 1535, 1536, 4096)] == [1024, 1024, 1024, 1024, 2048, 4096]
    assert whole_units(4096, 16384) == 16384


def test_checkpoint_every_is_checked_before_training(tmp_path):
    for bad in (-1, 3, 7, 2.5, True):  # negative, below one vector step of 8 envs, not an integer
        with pytest.raises(ValueError, match="checkpoint_every must be 0"):
            train("ClarityCoverageDecay-v0", "ppo", 1024, out_dir=tmp_path / "x", hyperparams=SMALL, progress=False,
                  checkpoint_every=bad)
    assert not (tmp_path / "x").exists()
    r = train("ClarityCoverageDecay-v0", "ppo", 1024, out_dir=tmp_path / "c", hyperparams={**SMALL, "n_epochs": 1},
              progress=False, checkpoint_every=512)
    assert sorted(p.name for p in (r.out_dir / "checkpoints").glob("*.zip")) == ["ppo_1024_steps.zip", "ppo_512_steps.zip"]


def test_cli_save_to_writes_the_policy_file(tmp_path, capsys):
    out, dst = tmp_path / "run", tmp_path / "ship" / "m.zip"
    rc = main(["train", "--steps", "1024", "--out", str(out), "--no-progress", "--checkpoint-every", "0", "--save-to",
               str(dst), "--set", "n_envs=8", "n_steps=128", "batch_size=256", "n_epochs=1"])
    text = capsys.readouterr().out
    assert rc == 0 and "steps: 1024 asked -> 1024 trained" in text
    assert dst.with_suffix(".safetensors").read_bytes() == (out / "model.safetensors").read_bytes()
    assert not dst.exists() and not (out / "checkpoints").exists()


def test_sigterm_stops_training_like_ctrl_c_and_saves(tmp_path):
    """A terminated run saves its model and policy file, writes train.json and exits 143, no traceback."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "clarity_gym", "train", "--steps", "100000000", "--out", str(out), "--no-progress",
           "--checkpoint-every", "1024", "--set", "n_envs=8", "n_steps=128", "batch_size=256", "n_epochs=1",
           "policy_kwargs={'net_arch': [16]}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env(),
                            cwd=Path(__file__).resolve().parents[1])
    try:
        deadline = time.monotonic() + 180
        while not list((out / "checkpoints").glob("*.zip")):  # training is under way
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint within 180 s"
            time.sleep(0.2)
        stdout, stderr = signal_and_wait(proc, signal.SIGTERM)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, stderr
    assert "Traceback" not in stderr and "terminated (SIGTERM)" in stderr
    info = json.loads((out / "train.json").read_text())
    assert info["interrupted"] and info["stopped_by"] == "SIGTERM" and 0 < info["steps"] < 100000000
    assert (out / "model.zip").exists() and (out / "model.safetensors").exists()
    env = gym.make("ClarityCoverageDecay-v0")
    make_policy(f"ppo:{out / 'model.safetensors'}", env).predict(env.reset(seed=0)[0])
