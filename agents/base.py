"""The policy contract shared by every baseline and RL agent, and the name -> policy registry.

A policy sees exactly what the env observes and answers Stable-Baselines3's
``predict(observation, state=None, episode_start=None, deterministic=True) -> (action, state)`` for a
single observation or a batch (leading axis), so tools treat baselines and SB3 models alike.
"""

from __future__ import annotations

import functools
import importlib
from typing import Any, Callable

import numpy as np
from gymnasium import spaces

from clarity_gym.batching import batch_obs, is_batched, unbatch_obs
from clarity_gym.residual import residual_action

__all__ = [
    "Policy",
    "POLICIES",
    "register_policy",
    "make_policy",
    "policy_factories",
    "is_batched",
    "batch_obs",
    "unbatch_obs",
    "residual_action",
    "split_nominal",
    "act_nominal",
    "nominal_state",
]


def wrong_env(where: str, needs: str, config, hint: str = "") -> ValueError:
    """The one-line error of a policy made in an env of another task: ``where`` needs ``needs``, and the
    env's config class (never its values) with an optional ``hint``."""
    got = "an env without a config" if config is None else f"a {type(config).__name__}"
    return ValueError(f"{where} needs {needs}, got {got}{hint}")


class Policy:
    """Base class: subclasses implement :meth:`act` on batches and, if stateful, :meth:`initial_state`.

    Recurrent state (a greedy target, an ergodic time average, ...) is a dict of arrays with a leading
    batch axis. ``predict`` uses the ``state`` passed in and returns the updated one (SB3's contract);
    with ``state=None`` it keeps the state inside the policy, so a plain ``predict(obs)`` loop works too.
    ``episode_start`` (bools, one per env) resets those rows. :meth:`reset` forgets the internal state.
    """

    #: Registry name; set by :func:`register_policy`.
    name: str = "policy"

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, config: Any = None):
        self.observation_space = observation_space
        self.action_space = action_space
        self.config = config
        self._state = None

    @classmethod
    def from_env(cls, env, **kwargs) -> "Policy":
        """Build from an env (or vector env): its spaces and its config (``env.unwrapped.config``)."""
        obs_space = getattr(env, "single_observation_space", env.observation_space)
        act_space = getattr(env, "single_action_space", env.action_space)
        config = getattr(env.unwrapped, "config", None) if hasattr(env, "unwrapped") else None
        if config is None:
            config = getattr(env, "config", None)
        return cls(obs_space, act_space, config, **kwargs)

    # -- to implement ---------------------------------------------------------------------------
    def initial_state(self, batch_size: int):
        """Recurrent state for ``batch_size`` fresh episodes (``None`` for a stateless policy)."""
        return None

    def act(self, observation, state, deterministic: bool = True):
        """Batched observation -> ``(actions (B, m), new state)``."""
        raise NotImplementedError

    # -- contract -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the internal recurrent state (the next ``predict(obs)`` starts a new episode)."""
        self._state = None

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        batched = is_batched(observation, self.observation_space)
        obs = observation if batched else batch_obs(observation, self.observation_space)
        first = next(iter(obs.values())) if isinstance(obs, dict) else obs
        B = len(first)
        internal = state is None
        st = self._state if internal else state
        if st is None or _batch_size(st) != B:
            st = self.initial_state(B)
        elif episode_start is not None and np.any(episode_start):
            st = _reset_rows(st, self.initial_state(B), np.asarray(episode_start, dtype=bool).reshape(B))
        actions, st = self.act(obs, st, deterministic)
        actions = np.asarray(actions, dtype=self.action_space.dtype).reshape(B, *self.action_space.shape)
        if internal:
            self._state = st
        return (actions if batched else actions[0]), st


def _batch_size(state) -> int:
    if state is None:
        return -1
    if isinstance(state, dict):
        return len(next(iter(state.values())))
    return len(state)


def _reset_rows(state, fresh, rows):
    if state is None:
        return None
    if isinstance(state, dict):
        out = {}
        for k, v in state.items():
            v = np.array(v, copy=True)
            v[rows] = fresh[k][rows]
            out[k] = v
        return out
    state = np.array(state, copy=True)
    state[rows] = fresh[rows]
    return state


# ------------------------------------------------------------------------------------- registry
#: name -> factory ``f(env, arg: str | None, **kwargs) -> Policy``; or a ``"module:attr"`` string naming
#: such a factory or a :class:`Policy` subclass, resolved on first use (keeps heavy imports lazy).
#: Built-in policies are registered in ``agents/__init__.py`` with such strings.
POLICIES: dict[str, Callable | str] = {}


def register_policy(name: str, factory: Callable | str | None = None):
    """Register ``factory`` under ``name``; usable as a decorator on a :class:`Policy` subclass
    (then ``factory(env, arg, **kw) = cls.from_env(env, **kw)``)."""

    def deco(obj):
        if isinstance(obj, type) and issubclass(obj, Policy):
            obj.name = name
            POLICIES[name] = lambda env, arg=None, **kw: obj.from_env(env, **kw)
        else:
            POLICIES[name] = obj
        return obj

    if factory is not None:
        return deco(factory)
    return deco


def make_policy(spec: str, env, **kwargs) -> Policy:
    """Policy from a spec ``"name"`` or ``"name:arg"`` (e.g. ``"greedy"``, ``"ppo:model.safetensors"``).

    Raises ``ValueError`` naming the spec when the name is not registered.
    """
    if not isinstance(spec, str):
        raise ValueError(f"policy spec must be a string such as 'greedy' or 'ppo:PATH', got {spec!r}")
    name, _, arg = spec.partition(":")
    if name not in POLICIES:
        raise ValueError(f"unknown policy {spec!r}; registered: {sorted(POLICIES)}")
    factory = POLICIES[name]
    if isinstance(factory, str):
        mod, _, attr = factory.partition(":")
        factory = getattr(importlib.import_module(mod), attr)
        if isinstance(factory, type) and issubclass(factory, Policy):
            cls = factory
            cls.name = name
            factory = lambda env, arg=None, **kw: cls.from_env(env, **kw)  # noqa: E731
        POLICIES[name] = factory
    return factory(env, arg or None, **kwargs)


def policy_factories(specs) -> dict[str, Callable]:
    """``{spec: env -> make_policy(spec, env)}``, e.g. the ``policies`` of :func:`clarity_gym.evaluation.evaluate`."""
    return {spec: functools.partial(make_policy, spec) for spec in specs}


def split_nominal(arg: str | None, kwargs: dict, env, default: str | None = None):
    """``(options text, nominal policy)`` of a filter's spec argument: everything after ``nominal=`` is the
    nominal's spec (``"margin=0.01,nominal=ppo:PATH"``); in Python ``kwargs["nominal"]`` (popped) may be a
    spec or a policy object; ``default`` is the nominal's spec when none is given (``None``: no nominal)."""
    arg, _, spec = (arg or "").partition("nominal=")
    nominal = kwargs.pop("nominal", None)
    if spec:
        nominal = make_policy(spec.strip(), env)
    elif isinstance(nominal, str):
        nominal = make_policy(nominal, env)
    elif nominal is None and default is not None:
        nominal = make_policy(default, env)
    return arg.rstrip(" ,;"), nominal


def nominal_state(nom) -> dict:
    """A filtered nominal policy's recurrent state as entries of its filter's state: ``nominal.<key>`` for a
    dict state, ``nominal`` for an array, none for ``None``."""
    if isinstance(nom, dict):
        return {f"nominal.{k}": v for k, v in nom.items()}
    return {} if nom is None else {"nominal": nom}


def initial_nominal_state(nominal, batch_size: int) -> dict:
    """A filtered nominal's initial state as its filter's entries (:func:`nominal_state`; none for an SB3
    model)."""
    return nominal_state(nominal.initial_state(batch_size) if isinstance(nominal, Policy) else None)


def reset_nominal(nominal) -> None:
    """Reset a filtered nominal policy, when it has ``reset``."""
    if nominal is not None and callable(getattr(nominal, "reset", None)):
        nominal.reset()


def act_nominal(nominal, observation, state: dict, deterministic: bool = True):
    """``(actions, entries)``: the nominal's actions on a batch and its new state as the filter's entries
    (:func:`nominal_state`), its state read back from the filter's ``state``; an SB3 model acts by
    ``predict``."""
    if isinstance(nominal, Policy):
        nom = {k[len("nominal."):]: v for k, v in state.items() if k.startswith("nominal.")} or state.get("nominal")
        actions, nom = nominal.act(observation, nom, deterministic)
    else:
        actions, nom = nominal.predict(observation, deterministic=deterministic)
    return actions, nominal_state(nom)
