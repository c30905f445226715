"""The field registry: a truth class registered once is a valid ``field`` everywhere, an unregistered name is
refused listing the registered ones, and the correlated filter's kernel keys are distinct from a truth's."""

import ast
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401 - registers the env ids
from clarity_gym.config import ConfigError
from clarity_gym.envs.coverage import config as coverage_config
from clarity_gym.envs.coverage import truths
from clarity_gym.envs.coverage.config import CoverageConfig
from clarity_gym.envs.coverage.truths import FIELDS, FieldTruth, register_field
from clarity_gym.envs.team.config import TeamConfig

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(grid_shape=(6, 6), horizon=1.0, dt=0.1)


class ToyTruth(FieldTruth):
    """A truth that drifts by ``field_kwargs['rate']`` per second, with no noise."""

    OPTIONS = frozenset({"rate"})

    def __init__(self, cfg):
        self.rate = float(self.options(cfg).get("rate", 1.0))
        self.shape = cfg.grid.shape

    def scale(self, cfg):
        return 2.0

    def reset(self, rng, scale):
        return np.full(self.shape, float(scale)), 0.0

    def advance(self, m, t0, step, Q, dt, streams, scale):
        return None, m + self.rate * dt, 0.0, streams


@pytest.fixture
def toy():
    register_field("toy", ToyTruth)
    try:
        yield ToyTruth
    finally:
        truths._REGISTRY.pop("toy")


def test_the_registry_is_the_config_s_list():
    assert coverage_config.FIELDS is FIELDS
    assert {"brownian", "stgp", "data"} <= set(FIELDS)
    for name, cls in FIELDS.items():
        assert issubclass(cls, FieldTruth) and cls.name == name
    with pytest.raises(TypeError):
        FIELDS["other"] = ToyTruth  # read-only: register_field is the way in


def test_no_other_module_lists_field_names():
    """The names of the built-in truths appear as string constants (docstrings aside) only in the registry's
    module and in the registered ids' specs."""
    allowed = {"clarity_gym/envs/coverage/truths.py", "clarity_gym/__init__.py"}
    found = []
    for path in (ROOT / "clarity_gym").rglob("*.py"):
        rel = path.relative_to(ROOT).as_posix()
        tree = ast.parse(path.read_text())
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and node.value in ("brownian", "stgp") and id(node) not in docs:
                found.append(rel)
    assert set(found) <= allowed, sorted(set(found) - allowed)


def test_a_registered_truth_is_a_valid_field_and_steps(toy):
    env = gym.make("ClarityCoverage-v0", field="toy", field_kwargs={"rate": 3.0}, obs_keys=("estimate",), **SMALL)
    obs, _ = env.reset(seed=0)
    m0 = env.unwrapped.state.m.copy()
    assert np.all(m0 == 2.0)
    obs, reward, *_, info = env.step(env.action_space.sample())
    np.testing.assert_allclose(env.unwrapped.state.m, m0 + 0.3)
    assert np.isfinite(info["rmse"]) and np.isfinite(reward)
    venv = gym.make_vec("ClarityCoverage-v0", num_envs=2, vectorization_mode="vector_entry_point", field="toy", **SMALL)
    venv.reset(seed=0)
    venv.step(venv.action_space.sample())
    team = gym.make("ClarityCoverageTeam-v0", field="toy", n_robots=2, **SMALL)
    team.reset(seed=0)
    team.step(team.action_space.sample())
    assert TeamConfig(field="toy", n_robots=2, **SMALL).field == "toy"


def test_a_registered_truth_refuses_options_it_does_not_take(toy):
    with pytest.raises(ValueError, match=r"field_kwargs.*'speed'.*'toy'"):
        gym.make("ClarityCoverage-v0", field="toy", field_kwargs={"speed": 1.0}, **SMALL)


@pytest.mark.parametrize("cls", [CoverageConfig, TeamConfig])
def test_an_unregistered_name_is_refused_listing_the_registered_ones(cls, toy):
    with pytest.raises(ValueError, match="config key 'field'") as e:
        cls(field="ocean", **SMALL)
    for name in FIELDS:
        assert repr(name) in str(e.value)
    truths._REGISTRY.pop("toy")
    with pytest.raises(ValueError, match="'toy'"):
        cls(field="toy", **SMALL)
    register_field("toy", ToyTruth)  # for the fixture to remove


def test_register_field_refuses_a_taken_name_and_other_classes(toy):
    with pytest.raises(ValueError, match="already registered"):
        register_field("toy", ToyTruth)
    with pytest.raises(ValueError, match="already registered"):
        register_field("brownian", ToyTruth)
    with pytest.raises(ValueError, match="FieldTruth"):
        register_field("plain", object)
    with pytest.raises(ValueError, match="name"):
        register_field("", ToyTruth)
    assert "plain" not in FIELDS


def test_register_field_as_a_decorator():
    try:
        @register_field("toy2")
        class Toy2(ToyTruth):
            pass

        assert FIELDS["toy2"] is Toy2 and Toy2.name == "toy2"
        gym.make("ClarityCoverage-v0", field="toy2", **SMALL).reset(seed=0)
    finally:
        truths._REGISTRY.pop("toy2", None)


def test_the_filter_s_and_the_truth_s_length_scales_are_distinct_keys():
    cfg = CoverageConfig(field="stgp", correlation="gp", correlation_length_scale=0.1, correlation_nu=0.5,
                         field_kwargs={"length_scale": 0.3, "nu": 2.5}, **SMALL)
    assert (cfg.correlation_length_scale, cfg.correlation_nu) == (0.1, 0.5)
    env = gym.make("ClarityCoverage-v0", field="stgp", correlation="gp", correlation_length_scale=0.1,
                   correlation_nu=0.5, field_kwargs={"length_scale": 0.3, "nu": 2.5}, **SMALL)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    filt = env.unwrapped.model.field.filter
    truth = env.unwrapped.model.field.truth(env.unwrapped.config).truth
    assert (filt.length_scale, filt.nu) == (0.1, 0.5)
    assert (truth.sampler.length_scale, truth.sampler.nu) == (0.3, 2.5)


@pytest.mark.parametrize("old, new", sorted(coverage_config.RENAMED_KEYS.items()))
def test_the_former_top_level_kernel_keys_are_refused_naming_the_new_key(old, new):
    value = 0.1 if old == "length_scale" else 0.5
    with pytest.raises(ConfigError, match=rf"'{old}' is now '{new}'"):
        gym.make("ClarityCoverage-v0", field="brownian", correlation="gp", **{old: value}, **SMALL)
    env = gym.make("ClarityCoverage-v0", field="brownian", **SMALL)
    with pytest.raises(ValueError, match=rf"'{old}' is now '{new}'"):
        env.reset(seed=0, options={old: value})
    with pytest.raises(ValueError, match=rf"'{old}' is now '{new}'"):
        gym.make("ClarityCoverageTeam-v0", **{old: value}, **SMALL)
    with pytest.raises(ValueError, match=rf"\b{new}\b"):
        gym.make("ClarityCoverage-v0", field="brownian", correlation="gp", **{new: -1.0}, **SMALL)
