"""The Gymnasium shells shared by every task: :class:`ModelEnv` (one env) and
:class:`~clarity_gym.envs.vector.ModelVectorEnv` (``num_envs`` envs on one leading batch axis, in
:mod:`clarity_gym.envs.vector`), both running a task's batched functional model.

A task supplies a config dataclass and a model; the model knows nothing of Gymnasium:

- ``model_cls(config, device=None, dtype=None)``; ``observation_space()``, ``action_space()``;
- ``reset(rng, batch) -> state`` and ``reset_many(rngs, configs) -> state`` (row ``i`` equal to
  ``reset(rngs[i], 1)`` under ``configs[i]``);
- ``step(state, action, rngs) -> (state, reward, terminated, truncated, metrics)``, where ``rngs[i]`` is
  row ``i``'s generator (read only by tasks with noisy steps);
- ``observe(state)``, ``metrics(state)``: batched arrays; a state is a :class:`BatchState`.

The task's single-env class (a :class:`ModelEnv` subclass) names them and adds the presentation:
``batch_info`` (the info dict from batched metrics), ``make_viewer`` and ``draw``. Its vector env is a
:class:`ModelVectorEnv` subclass naming that class as ``env_cls``; seeding, autoreset modes, per-env
reset configs, ``reset_mask``, ``SyncVectorEnv``'s info layout, ``max_episode_steps``, the torch
device and rendering live here once.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from .._backend import Backend, to_numpy
from ..config import from_overrides

__all__ = ["BatchState", "Masked", "check_action", "ModelEnv", "reset_each", "row_info", "row_normals"]


class BatchState:
    """Mixin for a task's state dataclass: every field is an array with a leading batch axis, or ``None``
    (an optional part the task does not use, e.g. the coverage field without a truth)."""

    def index(self, i):
        """Rows ``i`` (an int, slice or index array) of every field."""
        return type(self)(*(None if (v := getattr(self, f.name)) is None else v[i] for f in dataclasses.fields(self)))

    def assign(self, rows, other: BatchState, src=slice(None)):
        """Write rows ``src`` of ``other`` into rows ``rows`` of this state, in place."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not None:
                v[rows] = getattr(other, f.name)[src]

    @classmethod
    def concat(cls, parts, backend: Backend):
        if len(parts) == 1:
            return parts[0]
        return cls(
            *(
                None if getattr(parts[0], f.name) is None else backend.cat([getattr(p, f.name) for p in parts])
                for f in dataclasses.fields(cls)
            )
        )

    def to_numpy(self):
        return type(self)(*(None if (v := getattr(self, f.name)) is None else to_numpy(v) for f in dataclasses.fields(self)))


def reset_each(reset, rngs, configs, backend: Backend | None = None):
    """``reset_many`` by rows: row ``i`` is ``reset(rngs[i], 1, configs[i])``, the rows concatenated."""
    parts = [reset(rngs[i], 1, configs[i]) for i in range(len(rngs))]
    return type(parts[0]).concat(parts, backend or Backend())


def row_normals(rngs, k: int, batch: int) -> np.ndarray:
    """``(batch, k)`` standard normals: row ``i`` drawn from ``rngs[i]`` (so a batch draws what its rows'
    single envs draw, in the same order), or all from ``rngs`` if it is one generator."""
    if isinstance(rngs, np.random.Generator):
        return rngs.standard_normal((batch, k))
    if len(rngs) == 1:
        return rngs[0].standard_normal((1, k))
    return np.stack([rngs[i].standard_normal(k) for i in range(len(rngs))])


@dataclasses.dataclass
class Masked:
    """An info entry present only in the rows where ``mask`` holds (e.g. ``is_success`` at episode end)."""

    values: Any
    mask: Any


def row_info(info: dict, i: int = 0) -> dict:
    """Row ``i`` of a batched info dict as plain Python floats and bools (nested dicts too); a
    :class:`Masked` entry appears only where its mask holds."""
    out = {}
    for k, v in info.items():
        if isinstance(v, dict):
            out[k] = row_info(v, i)
            continue
        if isinstance(v, Masked):
            if not bool(v.mask[i]):
                continue
            v = v.values
        if not isinstance(v, np.ndarray):
            v = np.asarray(to_numpy(v))
        out[k] = bool(v[i]) if v.dtype == np.bool_ else float(v[i])
    return out


def check_action(name: str, value, shape: tuple, backend: Backend | None = None, batched: bool = False):
    """``value`` as a float64 array of ``shape`` in ``backend``'s namespace (default numpy); a
    ``ValueError`` naming ``name`` and the value for non-numeric or complex input, another shape, NaN or
    inf. ``batched``: the leading axis indexes envs; the error names those with non-finite entries."""
    if type(value).__module__.startswith("torch"):
        dtype, real = value.dtype, not value.is_complex()
    else:
        try:
            value = np.asarray(value)
        except (TypeError, ValueError):  # ragged nesting
            raise ValueError(f"{name} must be an array of shape {tuple(shape)}, got {value!r}") from None
        dtype, real = value.dtype, value.dtype.kind in "biuf"
    if not real:
        raise ValueError(f"{name} must be real numbers, got {dtype} values: {value!r}")
    b = backend or Backend()
    a = b.asarray(value, "float64")
    if tuple(a.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(a.shape)}: {value!r}")
    finite = to_numpy(b.xp.isfinite(a))
    if not finite.all():
        if batched:
            bad = np.flatnonzero(~finite.reshape(len(finite), -1).all(1))
            raise ValueError(f"{name} must be finite; envs {bad.tolist()} got {to_numpy(a)[bad].tolist()}")
        raise ValueError(f"{name} must be finite, got {value!r}")
    return a


def check_positive_int(name: str, value, allow_none: bool = False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer{' or None' if allow_none else ''}, got {value!r}")
    return int(value)


class _DropsViewer:
    """Pickles and deep-copies without its ``_viewer`` (pygame surfaces and windows do not pickle): the
    copy's next render makes a new one."""

    def __getstate__(self):
        d = self.__dict__.copy()
        d["_viewer"] = None
        return d


class ModelEnv(_DropsViewer, gym.Env):
    """``gym.make(env_id, render_mode=None, config=None, **overrides)``.

    ``config`` may be a config instance or a dict; keyword overrides win. Unknown keys and invalid values
    raise ``ValueError`` naming them. ``reset(options={...})`` applies config overrides from that reset on,
    except ``space_keys``, which fix the observation or action space.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}
    config_cls: type
    model_cls: type
    space_keys: frozenset = frozenset()
    #: Keys read only by ``reset`` (initial state, instance): they may differ between the envs of a batch.
    reset_keys: frozenset = frozenset()
    env_id: str = ""

    def __init__(self, render_mode: str | None = None, config=None, **overrides):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.config = self.make_config(config, overrides)
        self.render_mode = render_mode
        self._build()
        self._state = None
        self._ended = self._warned_ended = False
        self._trail: list = []
        self._viewer = None

    @classmethod
    def make_config(cls, config, overrides: dict):
        """The task config from a config instance or dict plus keyword overrides (validated)."""
        if isinstance(config, cls.config_cls):
            base, extra = config, {}
        else:
            base, extra = cls.config_cls(), dict(config or {})
        return from_overrides(cls.config_cls, base, {**extra, **overrides}, where=cls.env_id)

    @property
    def spec(self):
        """The ``EnvSpec`` ``gym.make`` gave this env, with ``max_episode_steps`` the config's step count
        (``round(horizon / dt)``): the env ends its episodes there itself, so no ``TimeLimit`` is
        registered (nothing truncates twice) and wrappers that read the spec, such as
        ``TimeAwareObservation``, see the true limit. ``None`` for an env made without ``gym.make``."""
        spec = self.__dict__.get("_spec")
        return None if spec is None else dataclasses.replace(spec, max_episode_steps=self.config.n_steps)

    @spec.setter
    def spec(self, value):
        self._spec = value

    @property
    def state(self):
        """The current model state, a batch of one (``state.x[0]`` is the robot's state); ``None`` before
        the first ``reset``. Read-only use: the env steps its own copy."""
        return self._state

    def _build(self):
        self.model = self.model_cls(self.config)
        self.observation_space = self.model.observation_space()
        self.action_space = self.model.action_space()

    # -- task hooks (shared with the vector env) -----------------------------------------------
    @staticmethod
    def batch_info(config, metrics: dict, reward, done) -> dict:
        """The info dict of a batch: the model's metrics plus the reward's terms (``reward_<term>``). Flat:
        every value a batched array (no nested dicts), the same keys at reset (terms zero) and at a step."""
        raise NotImplementedError

    @staticmethod
    def trail_points(state) -> np.ndarray:
        """Rendered trail positions ``(B, 2)`` of a batched state."""
        return state.x[:, :2]

    @classmethod
    def make_viewer(cls, config, render_mode: str):
        """The task's viewer: an object with ``close()``, drawn by :meth:`draw`."""
        raise NotImplementedError

    @staticmethod
    def draw(viewer, model, state, trail: np.ndarray) -> np.ndarray:
        """One frame of a one-row state (numpy, batch axis dropped) and its trail ``(k, 2)``."""
        return viewer.draw(state, trail)

    # -- gym API --------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            if not isinstance(options, dict):
                raise ValueError(f"reset options must be a dict of config overrides, got {options!r}")
            bad = sorted(self.space_keys & set(options))
            if bad:
                raise ValueError(f"reset options cannot change {bad}: they fix the spaces; pass them to gym.make")
            self.config = from_overrides(self.config_cls, self.config, options, where=self.env_id)
            self._build()
        self._state = self.model.reset(self.np_random, 1)
        self._ended = self._warned_ended = False
        self._trail = [np.array(self.trail_points(self._state)[0], dtype=np.float64)]
        if self.render_mode == "human":
            self.render()
        zero = np.zeros(1)
        return self._obs(), row_info(self.batch_info(self.config, self.model.metrics(self._state), zero, zero > 0))

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if self._ended and not self._warned_ended:
            gym.logger.warn(
                f"{self.env_id}: step() called after the episode ended (terminated or truncated); call reset(). "
                "The task keeps running past its end until then."
            )
            self._warned_ended = True
        a = check_action("action", action, self.action_space.shape)
        self._state, reward, term, trunc, metrics = self.model.step(self._state, a[None], (self.np_random,))
        self._trail.append(np.array(self.trail_points(self._state)[0], dtype=np.float64))
        limit = getattr(self.config, "trail_length", None)
        if limit is not None and len(self._trail) > limit + 1:
            del self._trail[0]
        info = row_info(self.batch_info(self.config, metrics, reward, term | trunc))
        self._ended = bool(term[0] or trunc[0])
        if self.render_mode == "human":
            self.render()
        return self._obs(), float(reward[0]), bool(term[0]), bool(trunc[0]), info

    def _obs(self):
        obs = self.model.observe(self._state)
        return {k: v[0] for k, v in obs.items()} if isinstance(obs, dict) else obs[0]

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human' to gym.make")
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        if self._viewer is None:
            self._viewer = self.make_viewer(self.config, self.render_mode)
        frame = self.draw(self._viewer, self.model, self._state.index(0), np.array(self._trail))
        return frame if self.render_mode == "rgb_array" else None

    def close(self):
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

