"""scripts/persistent_ppo.py: its argument checks and the warm start from the decay benchmark's PPO."""

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("persistent_ppo", ROOT / "scripts" / "persistent_ppo.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("argv, match", [
    (["--steps", "0"], "--steps"),
    (["--seed", "-1"], "--seed"),
    (["--checkpoint-every", "-5"], "--checkpoint-every"),
    (["--horizon", "nan"], "--horizon"),
    (["--init", "no/such/file.safetensors"], "--init"),
    (["--set", "learning_rate"], "--set"),
    (["--set", "clip_range=fast"], "'clip_range'"),
])
def test_bad_arguments_name_the_argument(argv, match):
    mod = _script()
    with pytest.raises(ValueError, match=match):
        mod.check(mod.parse(argv))


def test_set_overrides_read_literals():
    mod = _script()
    assert mod.overrides(["learning_rate=3e-4", "clip_range=lin_0.2", "n_epochs=10"]) == {
        "learning_rate": 3e-4, "clip_range": "lin_0.2", "n_epochs": 10}
    assert mod.schedules({"clip_range": "lin_0.2"})["clip_range"](0.5) == pytest.approx(0.1)


def test_warm_start_acts_as_the_decay_model():
    """Zero weights for soc and station: the warm-started policy's actions are the decay model's on the same
    ego maps and position, whatever the charge."""
    import torch
    from stable_baselines3 import PPO

    from clarity_gym.policy_file import load_policy

    mod = _script()
    init = ROOT / mod.INIT
    env = gym.make("ClarityPersistent-v0", obs_type="ego")
    model = PPO("MultiInputPolicy", env, policy_kwargs={"net_arch": [256, 256]}, n_steps=8, batch_size=8, device="cpu")
    mod.warm_start(model, init)
    decay = load_policy(init).policy
    obs, _ = env.reset(seed=0)
    for soc in (1.0, 0.3):
        o = {**obs, "soc": np.array([soc], np.float32)}
        a_new, _ = model.predict(o, deterministic=True)
        a_old, _ = decay.predict({k: v for k, v in o.items() if k not in ("soc", "station")}, deterministic=True)
        assert np.allclose(a_new, a_old, atol=1e-6)
    with torch.no_grad():
        w = model.policy.mlp_extractor.policy_net[0].weight
        assert w.shape[1] == 742 and torch.count_nonzero(w[:, -3:]) == 0  # soc (1) and station (2) come last
