"""Stable-Baselines3 models as policies of the common contract: specs ``ppo:PATH`` and ``sac:PATH``.

``PATH`` is a policy file (``.safetensors``: weights and plain data, :func:`clarity_gym.sb3.load_policy`;
``ppo:m`` finds ``m.safetensors``). A pickled SB3 ``.zip`` runs any code inside it when loaded, so it is
refused unless trusted: ``ppo:PATH,trust=1``.

A model saved by :func:`clarity_gym.training.train` records the env id and config overrides it was
trained on; the policy checks that the evaluation env is the same task (:func:`check_task`): every config
field equal except those of :data:`OBS_FIELDS` (``obs_type``, ``ego_pool``, ``obs_keys``, ``split``) and
the config class's ``REWARD_KEYS`` (fields that only weight the reward), else ``ValueError`` naming the
differing fields; fields of its ``DISTRIBUTION_KEYS`` (the start, the site, the target map, the prior:
what only changes which episodes are drawn) may differ with one :class:`ModelTaskWarning` naming them.
A coverage model trained on ``obs_type="ego"`` also runs in an env observing ``"dict"`` (the baselines'
observation): the ego observation is computed from the dict one (:func:`clarity_gym.envs.coverage.ego_from_dict`).
Actions are SB3's deterministic ``predict``. A residual model (trained with the hyper-parameter
``residual = SPEC``) acts as ``clip(base + scale * model)`` (:func:`agents.base.residual_action`), its base
policy built from the same env by :meth:`SB3Policy.from_env`; the base's recurrent state is this policy's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from gymnasium import spaces

from .base import Policy, make_policy, residual_action
from .options import parse_options

__all__ = ["ModelTaskWarning", "ResidualModel", "SB3Policy", "check_task", "config_differences", "make_ppo", "make_sac"]


#: Config fields a model may differ in from its evaluation env: those that only shape the observation
#: (``obs_type``, ``ego_pool``, ``obs_keys``: the coverage ``dict`` observation is converted to the model's
#: ``ego`` one, and the spaces are compared on their own) and the data ``split`` (a model trained on the
#: training split runs on the test split of the same task).
OBS_FIELDS = ("obs_type", "ego_pool", "obs_keys", "split")


def config_differences(a, b, ignore=OBS_FIELDS) -> list[str]:
    """Names of the dataclass fields in which configs ``a`` and ``b`` differ (arrays compared by value),
    leaving out the fields in ``ignore`` (:data:`OBS_FIELDS`) and those that only weight the reward (the
    config class's ``REWARD_KEYS``, e.g. the landing task's: a model trained on a shaped reward flies the
    same task)."""
    out = []
    ignore = set(ignore) | set(getattr(type(a), "REWARD_KEYS", ()))
    for f in dataclasses.fields(a):
        if f.name in ignore:
            continue
        x, y = getattr(a, f.name), getattr(b, f.name, None)
        try:
            same = bool(np.array_equal(np.asarray(x, dtype=object), np.asarray(y, dtype=object))) if not isinstance(x, dict) else x == y
        except Exception:  # noqa: BLE001  (incomparable values differ)
            same = False
        if not same:
            out.append(f.name)
    return out


class ModelTaskWarning(UserWarning):
    """A model runs on episodes drawn otherwise than in its training env (config ``DISTRIBUTION_KEYS``)."""


def check_task(path, env_id, config, trained, ignore=OBS_FIELDS) -> None:
    """``ValueError`` naming the fields in which ``config`` (the env's) differs from ``trained`` (the
    model's training env's, of ``env_id``), those of ``ignore`` and the class's ``REWARD_KEYS`` left out;
    when only fields of the class's ``DISTRIBUTION_KEYS`` differ, one :class:`ModelTaskWarning` naming them."""
    import warnings

    diff = config_differences(config, trained, ignore)
    if not diff:
        return
    allowed = set(getattr(type(config), "DISTRIBUTION_KEYS", ()))
    wrong = [k for k in diff if k not in allowed]
    keys = wrong or diff

    def detail(keys):
        return ", ".join(f"{k}: env {getattr(config, k)!r} vs model {getattr(trained, k)!r}" for k in keys)

    if wrong:
        raise ValueError(f"{path}: env config differs from the model's training env ({env_id}) in {detail(keys)}")
    warnings.warn(f"{path}: the env draws its episodes otherwise than the model's training env ({env_id}) in "
                  f"{detail(keys)}", ModelTaskWarning, stacklevel=4)


class ResidualModel(Policy):
    """A loaded model that may be a residual one (``self.residual``: ``{"policy": SPEC, "scale": s}`` or
    ``None``): :meth:`from_env` makes its base policy from the env, whose recurrent state is this policy's,
    and :meth:`add_base` turns the model's actions into ``clip(base + s * model)``."""

    residual: dict | None = None
    base: Policy | None = None
    path = None

    @classmethod
    def from_env(cls, env, **kwargs):
        """As :meth:`Policy.from_env`; a residual model's base policy is made from ``env`` too."""
        policy = super().from_env(env, **kwargs)
        if policy.residual is not None:
            from clarity_gym.sb3 import named_by

            with named_by(policy.path):  # the file names its base: no trust, no zip, no cycle
                policy.base = make_policy(policy.residual["policy"], env)
        return policy

    def initial_state(self, batch_size: int):
        return None if self.base is None else self.base.initial_state(batch_size)

    def reset(self) -> None:
        super().reset()
        if self.base is not None:
            self.base.reset()

    def add_base(self, observation, actions, state):
        """``(actions, state)`` as the env takes them: the model's own, or the base's corrected by them."""
        if self.residual is None:
            return actions, state
        if self.base is None:
            raise ValueError(f"{self.path} is a residual model: make it with {type(self).__name__}.from_env(env) "
                             "or make_policy")
        base, state = self.base.act(observation, state, True)
        base = np.reshape(base, np.shape(actions))
        return residual_action(base, actions, self.residual["scale"], self.action_space), state


class SB3Policy(ResidualModel):
    """A loaded SB3 model (``algo`` ``"ppo"`` or ``"sac"``) behind :class:`agents.base.Policy`."""

    def __init__(self, observation_space, action_space, config=None, path=None, algo: str = "ppo", device: str = "cpu",
                 trust: bool = False):
        super().__init__(observation_space, action_space, config)
        if not path:
            raise ValueError(f"{algo} policy needs a model path: '{algo}:PATH/TO/model.safetensors'")
        if trust not in (True, False):  # 0 and 1 too
            raise ValueError(f"{algo} option 'trust' must be 0 or 1, got {trust!r}")
        from clarity_gym.sb3 import load_policy

        loaded = load_policy(path, algo, trust=bool(trust), device=device)
        self.model, self.path, self.algo = loaded.policy, loaded.path, algo
        p = self.path
        self.env_id = loaded.env_id
        self.env_kwargs = dict(loaded.env_kwargs or {})
        self.residual, self.base = loaded.residual, None
        self._ego_model = None
        from clarity_gym.residual import VECTOR_KEYS

        if any(k in self.env_kwargs for k in VECTOR_KEYS):
            raise ValueError(f"{p}: a team model (one robot's policy, trained on {self.env_id}): "
                             f"use team-{algo}:{p}")
        trained = self._check_task(config)
        mspace = self.model.observation_space
        if _same_space(mspace, observation_space):
            self._convert = None
        elif _is_coverage_dict(observation_space) and self.env_kwargs.get("obs_type") == "ego":
            from clarity_gym.envs.coverage import CoverageModel

            pool = trained.ego_pool if trained is not None else self.env_kwargs.get("ego_pool", config.ego_pool)
            keys = trained.obs_keys if trained is not None else tuple(self.env_kwargs.get("obs_keys", config.obs_keys))
            self._ego_model = CoverageModel(dataclasses.replace(config, obs_type="ego", ego_pool=pool, obs_keys=keys))
            if not _same_space(self._ego_model.observation_space(), mspace):
                raise ValueError(f"{p}: the model's observation space {mspace} does not fit this env's ego observation")
            self._convert = "ego_from_dict"
        else:
            raise ValueError(f"{p}: model observation space {mspace} does not match the env's {observation_space}")
        if self.model.action_space.shape != action_space.shape:
            raise ValueError(f"{p}: model action shape {self.model.action_space.shape} != env's {action_space.shape}")

    def _check_task(self, config):
        """The env this policy runs in must be the task the model was trained on (:func:`check_task`);
        returns the training env's config (``None`` when the model or the env does not say)."""
        if self.env_id is None or config is None or not dataclasses.is_dataclass(config):
            return None
        import gymnasium as gym

        import clarity_gym  # noqa: F401

        env = gym.make(self.env_id, **self.env_kwargs)
        trained = getattr(env.unwrapped, "config", None)
        env.close()
        if trained is None or type(trained) is not type(config):
            raise ValueError(f"{self.path}: trained on {self.env_id}, whose config type differs from this env's")
        check_task(self.path, self.env_id, config, trained)
        return trained

    def act(self, observation, state, deterministic: bool = True):
        seen = observation
        if self._convert == "ego_from_dict":
            from clarity_gym.envs.coverage import ego_from_dict

            seen = ego_from_dict(self._ego_model, observation)
        actions, _ = self.model.predict(seen, deterministic=deterministic)
        return self.add_base(observation, actions, state)


def _same_space(a: spaces.Space, b: spaces.Space) -> bool:
    if isinstance(a, spaces.Dict) != isinstance(b, spaces.Dict):
        return False
    if isinstance(a, spaces.Dict):
        return set(a.spaces) == set(b.spaces) and all(_same_space(a[k], b[k]) for k in a.spaces)
    return a.shape == b.shape and np.array_equal(a.low, b.low) and np.array_equal(a.high, b.high)


def _is_coverage_dict(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Dict) and {"state", "clarity", "target"} <= set(space.spaces)


def _make(algo):
    def factory(env, arg=None, **kwargs) -> SB3Policy:
        path, _, rest = (arg or "").partition(",")
        opts = {**parse_options(rest, {"trust": False}, algo), **kwargs}
        return SB3Policy.from_env(env, path=path.strip() or None, algo=algo, **opts)

    factory.__doc__ = (f"Registry factory: ``'{algo}:PATH'`` loads a {algo.upper()} policy file; "
                       f"``'{algo}:PATH,trust=1'`` also a pickled SB3 zip (it runs the code inside).")
    return factory


make_ppo = _make("ppo")
make_sac = _make("sac")
