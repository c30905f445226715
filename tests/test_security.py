"""Model files load no code: the project's policy files hold weights and plain data only; a pickled SB3
zip (which runs any code inside it when loaded) is refused unless trusted; every model load goes through
the one loader (clarity_gym.policy_file)."""

from __future__ import annotations

import base64
import json
import pickle
import re
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from agents import make_policy
from clarity_gym.sb3 import load_policy

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "agents" / "models" / "ppo_coverage_decay.safetensors"
#: Actions of the SB3 zip this file was converted from (PPO.load, deterministic predict) on the 100
#: observations of :func:`_observations`, float32 little-endian; bitwise equal to this file's actions.
REFERENCE_ACTIONS = "OpmcPgAAgD8nj00/qx0wP9lvJ77QD0a/XQTrPkIYpbvyLM+9AACAP7Lvnz4AAIA/BGRev25bKT+nSZG+UicfP2lXOD8AAIA/fl1bOwAAgD+3ujC/OrC/PtEdXr+fiLA9gkPXPjx2yr3yS9I+AACAP7dnNL6oWUE/cGlDvBe5Ij4opmY+AACAP5HiD78AAIA/6x1bv8u+lb42SrW+YJ5EPxObjj4AAIA/IGSUPAAAgD/z7hy/WJMtPkIDhD4AAIA/v6oUP73g7L4JUzk+Fs1vPxJ+mT4AAIA/QKhPPgAAgD/CZiY/1Bj2Pl+ddb6MvBk/k/YOPyuWmz72V2y+uXMTP6r4WT8FLwk/AACAv4gyjL0gHyQ9I+cPP8iJ8r4AAIA/1K5pPyJSNz4WQhG/6G1CPzct+T2+Shu/ZWoEPwAAgD+ZrtQ+AACAPxsUoz0AAIA/TfwuPwAAgD/Cbjq+J4ZCvmmhQL4xBRw/BsIEPwAAgD+3Z3S+AACAPy2ArL6zpLY+CG0mvwAAgD9C0dG+IHmRPsPQVL6hbHI/8bpnPgAAgD8hLHS/N1mwPiPdxb1vg1I+8weOPQAAgD/RSz2+AACAP1jCQDwAAIA/BekNPwAAgD+DOwS+Huj3OxdLPb4wj66+AACAP2Jy6r4vXAG/ZwgjPpRMaL5WoBc/qdf+PTeMSD8aH2U9AACAP7zqhb4AAIA/18dFvzb9n77Aens8AACAP7RsiLwAAIA/zdxBPySI0L5gwP4+EkIjPxGkOb8MRYk93CAyvRRJub3WqTw9op4vv1lOBr8TpMM+u170PfDFdT8fdmK/oZMlP1D5P7+oXnw/AeIqPwAAgD9wxwq/skaGveDZJ72aWDg/JJf/PjiuhTyYd+e8kjkePw+Bhb0HWh0/UOCZvnrAbD/lkh8/AACAv0G2lb78D2y9+hhgv8BpYz/ltZg+fWArP+kHA7/ODXI/ZJf5PNBtUT7Xghk/FeeePkqeBj8AAIA/OllfvQAAgD9GSXy9QMIhP5PrNb6nURI/LEkpvoUPDz+cmVK/AACAP7C2Br8AAIA/A4LDPQAAgD8="


class _Payload:
    """Unpickling it creates the file ``path``: what a malicious model would do, harmlessly."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _crafted_zip(path: Path, marker: Path, ppo_keys: bool = True) -> Path:
    payload = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    data = {"policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": payload}}
    if ppo_keys:
        data.update(clip_range=0.2, n_epochs=10)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("policy.pth", b"")
        z.writestr("_stable_baselines3_version", "2.3.0")
    return path


def test_a_pickled_zip_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    bad = _crafted_zip(tmp_path / "model.zip", marker)
    env = gym.make("ClarityCoverageDecay-v0")
    for spec in (f"ppo:{bad}", f"ppo:{bad},trust=0"):
        with pytest.raises(ValueError, match=r"pickled Stable-Baselines3 zip.*trust=1.*export_model\.py|pickled.*export_model.*trust=1"):
            make_policy(spec, env)
    with pytest.raises(ValueError, match="refused"):
        load_policy(bad)
    assert not marker.exists()
    # the file is live: trusting it runs its pickle (then fails as no model)
    with pytest.raises(ValueError, match="not a loadable ppo model"):
        make_policy(f"ppo:{bad},trust=1", env)
    assert marker.exists()


def test_files_that_are_no_model_are_named(tmp_path):
    env = gym.make("ClarityCoverageDecay-v0")
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("readme.txt", "hello")
    with pytest.raises(ValueError, match="other.zip.*not a Stable-Baselines3 model"):
        make_policy(f"ppo:{other},trust=1", env)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(ValueError, match="junk.safetensors.*not a policy file"):
        make_policy(f"ppo:{junk}", env)
    from safetensors.numpy import save_file

    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": np.zeros(3, np.float32)}, str(foreign))
    with pytest.raises(ValueError, match="not a clarity_gym policy file"):
        make_policy(f"ppo:{foreign}", env)
    with pytest.raises(ValueError, match="'trust' must be 0 or 1"):
        make_policy(f"ppo:{COMMITTED},trust=yes", env)
    with pytest.raises(ValueError, match="unknown option"):
        make_policy(f"ppo:{COMMITTED},trsut=1", env)


def test_an_algo_mismatch_is_named(tmp_path):
    env = gym.make("ClarityCoverageDecay-v0")
    with pytest.raises(ValueError, match="ppo policy, not sac.*'ppo:"):
        make_policy(f"sac:{COMMITTED}", env)
    marker = tmp_path / "pwned"
    bad = _crafted_zip(tmp_path / "m.zip", marker)
    with pytest.raises(ValueError, match="SB3 ppo model, not sac"):
        make_policy(f"sac:{bad},trust=1", env)
    assert not marker.exists()


def _observations(space, n=100):
    rng = np.random.default_rng(0)
    return [{k: rng.uniform(s.low, s.high).astype(s.dtype) for k, s in space.spaces.items()} for _ in range(n)]


def test_the_committed_model_is_a_policy_file_that_acts_as_the_sb3_zip_did():
    assert COMMITTED.stat().st_size <= 2_000_000
    assert not list(COMMITTED.parent.glob("*.zip"))
    from safetensors import safe_open

    with safe_open(str(COMMITTED), framework="np") as f:
        header = json.loads(f.metadata()["clarity_gym.sb3_policy"])
        assert all(k.startswith(("mlp_extractor.policy_net.", "action_net.", "log_std")) for k in f.keys())
    assert ":serialized:" not in json.dumps(header)
    assert header["algo"] == "ppo" and header["env_id"] == "ClarityCoverageDecay-v0" and header["env_kwargs"] == {"obs_type": "ego"}
    loaded = load_policy(COMMITTED)
    obs = _observations(loaded.observation_space)
    want = np.frombuffer(base64.b64decode(REFERENCE_ACTIONS), dtype="<f4").reshape(100, 2)
    got = np.stack([loaded.policy.predict(o, deterministic=True)[0] for o in obs])
    # float32 matrix products differ in their last bits between CPUs (vector width, summation order)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # the registry spec finds it without the suffix and runs it in the baselines' dict-observation env
    policy = make_policy(f"ppo:{COMMITTED.with_suffix('')}", gym.make("ClarityCoverageDecay-v0"))
    assert policy.path == COMMITTED


_LOAD = re.compile(r"([\w.\[\]()\"']+)\.load\(")
#: Loaders that run no code from the file (``torch.load`` only with ``weights_only=True``).
_SAFE_LOADS = {"np", "json", "tomllib"}


def test_every_model_load_goes_through_the_safe_loader():
    found = []
    for pkg in ("agents", "clarity_gym", "scripts"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for n, line in enumerate(path.read_text().splitlines(), 1):
                for m in _LOAD.finditer(line):
                    who = m.group(1)
                    if who in _SAFE_LOADS or (who == "torch" and "weights_only=True" in line):
                        continue
                    found.append((str(path.relative_to(ROOT)), who))
    assert found == [("clarity_gym/policy_file.py", "_algo_class(algo)")], found


# -------------------------------------------------------------- what a policy file's header may name
def _crafted_policy(path: Path, **header_changes) -> Path:
    """The committed policy file with its header changed (``None`` removes a key)."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(COMMITTED), framework="pt") as f:
        header = json.loads(f.metadata()["clarity_gym.sb3_policy"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    for k, v in header_changes.items():
        if v is None:
            header.pop(k, None)
        else:
            header[k] = v
    save_file(tensors, str(path), metadata={"clarity_gym.sb3_policy": json.dumps(header)})
    return path


def test_a_residual_base_named_by_a_file_never_grants_trust_nor_loads_a_zip(tmp_path):
    marker = tmp_path / "pwned"
    evil = _crafted_zip(tmp_path / "other.zip", marker)
    env = gym.make("ClarityCoverageDecay-v0")
    for base in (f"ppo:{evil},trust=1", f"ppo:{evil}", f"ppo:{evil.with_suffix('')}, TRUST = 1",
                 f"cbf-qp:nominal=ppo:{evil},trust=1"):
        f = _crafted_policy(tmp_path / "m.safetensors", residual={"policy": base, "scale": 0.5})
        with pytest.raises(ValueError, match=r"m\.safetensors.*(trust|zip)"):
            make_policy(f"ppo:{f}", env)
        with pytest.raises(ValueError, match="(trust|zip)"):
            load_policy(f)
    # a zip named without its suffix is found by the loader, and refused there (nothing in the text says zip)
    inner = _crafted_policy(tmp_path / "inner.safetensors", residual={"policy": f"ppo:{evil.with_suffix('')}", "scale": 0.5})
    with pytest.raises(ValueError, match=r"inner\.safetensors names .*other\.zip.*an SB3 zip"):
        make_policy(f"ppo:{inner}", env)
    assert not marker.exists()


def test_a_policy_file_naming_itself_is_a_cycle_not_a_recursion_error(tmp_path):
    env = gym.make("ClarityCoverageDecay-v0")
    me = tmp_path / "me.safetensors"
    _crafted_policy(me, residual={"policy": f"ppo:{me}", "scale": 0.5})
    with pytest.raises(ValueError, match=r"me\.safetensors.*cycle"):
        make_policy(f"ppo:{me}", env)
    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    _crafted_policy(a, residual={"policy": f"ppo:{b}", "scale": 0.5})
    _crafted_policy(b, residual={"policy": f"ppo:{a}", "scale": 0.5})
    with pytest.raises(ValueError, match="cycle"):
        make_policy(f"ppo:{a}", env)


def test_a_chain_of_policy_files_is_bounded(tmp_path):
    from clarity_gym.sb3 import MAX_CHAIN

    env = gym.make("ClarityCoverageDecay-v0")
    files = [tmp_path / f"m{i}.safetensors" for i in range(MAX_CHAIN + 2)]
    _crafted_policy(files[-1])
    for here, nxt in zip(files[:-1], files[1:]):
        _crafted_policy(here, residual={"policy": f"ppo:{nxt}", "scale": 0.1})
    with pytest.raises(ValueError, match=f"longer than {MAX_CHAIN}"):
        make_policy(f"ppo:{files[0]}", env)
    # a chain within the bound loads, and acts as base + scale * correction
    policy = make_policy(f"ppo:{files[-3]}", env)
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(policy.predict(obs)[0])


@pytest.mark.parametrize("env_id", ["os:Evil-v0", "CartPole-v1", "gymnasium.envs.classic_control:CartPole-v1", 7, "x" * 500])
def test_a_header_env_id_names_only_this_packages_ids(tmp_path, env_id):
    f = _crafted_policy(tmp_path / "m.safetensors", env_id=env_id)
    with pytest.raises(ValueError, match=r"m\.safetensors: env_id .* not a registered clarity_gym id"):
        load_policy(f)


@pytest.mark.parametrize("cls", ["torch.nn.Linear", "torch.nn.Module", "torch.nn.__class__", "os.system",
                                 "stable_baselines3.common.torch_layers.BaseFeaturesExtractor.__subclasses__"])
def test_a_header_names_only_activations_and_sb3_extractors(tmp_path, cls):
    from safetensors import safe_open

    with safe_open(str(COMMITTED), framework="pt") as f:
        kwargs = json.loads(f.metadata()["clarity_gym.sb3_policy"])["policy_kwargs"]
    f = _crafted_policy(tmp_path / "m.safetensors", policy_kwargs={**kwargs, "activation_fn": {"__class__": cls}})
    with pytest.raises(ValueError, match="m\\.safetensors|names"):
        load_policy(f)


@pytest.mark.parametrize("net_arch", [{"pi": [10**6, 10**6], "vf": [64]}, {"pi": [64, 64], "vf": [60000] * 20},
                                      [2**40], [True, 3], "big"])
def test_a_huge_net_arch_is_refused_before_anything_is_built(tmp_path, net_arch):
    from safetensors import safe_open

    with safe_open(str(COMMITTED), framework="pt") as f:
        kwargs = json.loads(f.metadata()["clarity_gym.sb3_policy"])["policy_kwargs"]
    f = _crafted_policy(tmp_path / "m.safetensors", policy_kwargs={**kwargs, "net_arch": net_arch})
    with pytest.raises(ValueError, match=r"m\.safetensors.*(net_arch|outside|parameters)"):
        load_policy(f)


@pytest.mark.parametrize("space", [{"type": "Box", "shape": [10**7, 10**7], "dtype": "<f4", "low": -1.0, "high": 1.0},
                                   {"type": "Box", "shape": [2], "dtype": "|O", "low": -1.0, "high": 1.0},
                                   {"type": "Nope"}, "Box"])
def test_a_header_space_is_checked_before_it_is_built(tmp_path, space):
    f = _crafted_policy(tmp_path / "m.safetensors", action_space=space)
    with pytest.raises(ValueError, match=r"m\.safetensors"):
        load_policy(f)
