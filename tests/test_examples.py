"""Smoke runs of ``examples/``: each script's ``main([...])`` on a few hundred steps, checked for results."""

import ast
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = sorted(EXAMPLES.glob("*.py"))


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"clarity_examples_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Small networks on a shared 2-core machine: one intra-op thread is several times faster."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.name)
def test_every_example_says_what_it_shows_and_how_to_run_it(path):
    doc = ast.get_docstring(ast.parse(path.read_text()))
    assert doc and "Run:" in doc and f"examples/{path.name}" in doc, path.name
    assert "--steps" in doc or "--total-timesteps" in doc, path.name


def test_cleanrl_ppo(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    num_envs = 4
    out = _load("cleanrl_ppo").main(["--total-timesteps", "512", "--num-envs", str(num_envs), "--num-steps", "64",
                                      "--update-epochs", "2", "--num-minibatches", "2"])
    assert out["global_step"] == 512
    assert len(out["losses"]) == 2 and all(math.isfinite(v) for v in out["losses"])
    assert out["param_change"] > 0
    # 128 steps per env: every env ends its 100-step episode once, and its next step (the autoreset) is masked
    assert out["masked_steps"] == num_envs
    assert len(out["episode_returns"]) == num_envs and np.isfinite(out["episode_returns"]).all()


def test_sb3_video(tmp_path, monkeypatch):
    pytest.importorskip("moviepy")
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    monkeypatch.chdir(tmp_path)
    argv = ["--total-timesteps", "256", "--video-length", "20", "--out", str(tmp_path / "videos")]
    path = _load("sb3_video").main(argv)
    assert path.parent == tmp_path / "videos" and path.suffix == ".mp4"
    assert path.stat().st_size > 0
    n_frames, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    assert n_frames == 21  # the reset frame and one per step


def test_torchrl_env(tmp_path, monkeypatch):
    pytest.importorskip("torchrl")
    monkeypatch.chdir(tmp_path)
    rollout, batched, vector = _load("torchrl_env").main(["--steps", "50", "--num-envs", "2"])
    assert tuple(rollout.batch_size) == (50,)
    assert rollout["next", "clarity"].shape == (50, 2500)
    assert rollout["next", "reward"].isfinite().all()
    assert tuple(batched.batch_size) == (2, 50)
    assert tuple(vector.batch_size) == (2, 50) and vector["next", "reward_deficit_decrease"].shape == (2, 50)


def test_rllib_team(tmp_path, monkeypatch):
    pytest.importorskip("ray.rllib")  # the rllib extra (its own environment: RLlib pins an older Gymnasium)
    monkeypatch.chdir(tmp_path)
    out = _load("rllib_team").main(["--iterations", "1", "--steps", "80", "--horizon", "2"])
    team, single = out["team"], out["single"]
    assert team["modules"] == ["shared"]  # one policy for every robot
    assert team["env_steps"] == 80 and single["env_steps"] == 80
    for run in (team, single):  # 20-step episodes: each iteration ends some, so its mean return is a number
        assert all(math.isfinite(v) for v in run["losses"] + run["returns"])
