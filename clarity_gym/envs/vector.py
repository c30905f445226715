"""The vector-env shell shared by every task: :class:`ModelVectorEnv` runs ``num_envs`` envs of a task's
batched model on one leading batch axis (seeding, autoreset modes, per-env reset configs,
``reset_mask``, ``SyncVectorEnv``'s info layout, ``max_episode_steps``, the torch device and rendering);
the task's single-env class (:class:`~clarity_gym.envs.base.ModelEnv`) supplies the model and the
presentation."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .._backend import Backend, to_numpy
from ..config import from_overrides
from .base import Masked, ModelEnv, _DropsViewer, check_action, check_positive_int

__all__ = ["ModelVectorEnv"]


class _LazyGenerators:
    """The generators of envs ``idx`` as a sequence, each made only when indexed."""

    def __init__(self, make, idx):
        self._make, self._idx = make, idx

    def __len__(self):
        return len(self._idx)

    def __getitem__(self, j):
        return self._make(int(self._idx[j]))


class ModelVectorEnv(_DropsViewer, VectorEnv):
    """``num_envs`` copies of a task (its single env: :attr:`env_cls`) stepped together in one batch.

    For the same seeds and actions its observations, rewards, terminations, truncations and infos are
    those of ``num_envs`` single envs in a ``SyncVectorEnv`` (bitwise with float64 states).

    ## Arguments
    ``Cls(num_envs, config=None, *, device=None, dtype=None, autoreset_mode=AutoresetMode.NEXT_STEP,
    env_configs=None, chunk_size=None, max_episode_steps=None, render_mode=None, **overrides)``;
    ``gym.make_vec(id, num_envs=N, ...)`` passes the same keywords.

    - ``config`` / ``overrides``: config fields shared by every env (validated; unknown keys raise).
    - ``env_configs``: optional list of ``num_envs`` dicts overriding the task's reset-time keys
      (``env_cls.reset_keys``) per env.
    - ``device``: ``None`` (numpy) or a torch device for tasks whose model runs on torch; the batch lives
      there and ``reset`` / ``step`` return tensors on it. ``dtype``: the model's float type option.
    - ``autoreset_mode``: ``NEXT_STEP`` (Gymnasium's default) or ``SAME_STEP`` (the ending step returns
      the reset observation; the last one is in ``infos["final_obs"]``, its info in
      ``infos["final_info"]``). ``metadata["autoreset_mode"]`` says which.
    - ``chunk_size``: envs per model call (numpy default 1024: every temporary stays small enough for
      the allocator to reuse; torch default: the whole batch).
    - ``max_episode_steps``: optional extra step limit (truncation), like ``gym.make``'s ``TimeLimit``.
    - ``render_mode``: ``None`` or ``"rgb_array"`` (:meth:`render` returns one frame per env).

    ## Seeding
    Every env has its own ``np.random.Generator``: ``reset(seed=s)`` seeds env ``i`` with ``s + i`` (a
    list gives one seed per env, ``None`` keeps that env's generator), as ``SyncVectorEnv`` seeds its
    sub-envs; resets and noisy steps draw from the same generators.

    ## Reset options
    Config keys (except the space keys) change the shared config from that reset on;
    ``options["reset_mask"]`` (bool array of ``num_envs``) resets only the marked envs.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30, "autoreset_mode": AutoresetMode.NEXT_STEP}
    env_cls: type[ModelEnv]
    #: ``dtype`` when none is passed (a task may trade bitwise parity for speed by default).
    default_dtype: str | None = None

    def __init__(
        self,
        num_envs: int = 1,
        config=None,
        *,
        device=None,
        dtype=None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        env_configs: list[dict] | None = None,
        chunk_size: int | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **overrides,
    ):
        self.num_envs = check_positive_int("num_envs", num_envs)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        try:
            mode = autoreset_mode if isinstance(autoreset_mode, AutoresetMode) else AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, got {autoreset_mode!r}"
            ) from None
        if mode == AutoresetMode.DISABLED:
            raise ValueError("autoreset_mode DISABLED is not supported; use NEXT_STEP or SAME_STEP")
        self.max_episode_steps = check_positive_int("max_episode_steps", max_episode_steps, allow_none=True)
        self.env_id = self.env_cls.env_id
        self.config = self.env_cls.make_config(config, overrides)
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode, "render_fps": self.env_cls.metadata["render_fps"]}
        self.render_mode = render_mode
        self._viewer = None
        self._env_overrides = self._check_env_configs(env_configs)
        self.model = self.env_cls.model_cls(self.config, device=device, dtype=self.default_dtype if dtype is None else dtype)
        self.device = self.model.device
        self._b = Backend(self.device)
        if chunk_size is None:
            chunk_size = self.num_envs if self._b.is_torch else 1024
        self.chunk_size = min(check_positive_int("chunk_size", chunk_size), self.num_envs)
        self._slices = [slice(i, min(i + self.chunk_size, self.num_envs)) for i in range(0, self.num_envs, self.chunk_size)]
        self._build_configs()

        self.single_observation_space = self.model.observation_space()
        self.single_action_space = self.model.action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._seeds: list[int | None] = [None] * self.num_envs
        self._chunks: list | None = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._scratch = np.random.default_rng(0)
        self._init_render()

    def _init_render(self):
        """Render state: a ring buffer of the last ``trail_length + 1`` positions of every env."""
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        if self.render_mode is not None:
            length = getattr(self.config, "trail_length", self.config.n_steps)
            self._trail = np.zeros((length + 1, self.num_envs, 2))
            self._trail_at = 0
            self._trail_count = np.zeros(self.num_envs, dtype=np.int64)

    # -- configuration --------------------------------------------------------------------------
    def _check_env_configs(self, env_configs):
        if env_configs is None:
            return None
        env_configs = list(env_configs)
        if len(env_configs) != self.num_envs:
            raise ValueError(f"env_configs must have one dict per env ({self.num_envs}), got {len(env_configs)}")
        keys = self.env_cls.reset_keys
        for i, c in enumerate(env_configs):
            if not isinstance(c, dict):
                raise ValueError(f"env_configs[{i}] must be a dict of config overrides, got {c!r}")
            bad = sorted(set(c) - keys)
            if bad:
                raise ValueError(f"env_configs[{i}] keys {bad} cannot differ between envs; per-env keys: {sorted(keys)}")
        return [dict(c) for c in env_configs]

    def _build_configs(self):
        """Per-env configs: the shared config, or it with each env's reset-time overrides."""
        if self._env_overrides is None:
            self._configs = [self.config] * self.num_envs
        else:
            cls = self.env_cls.config_cls
            self._configs = [
                from_overrides(cls, self.config, o, where=f"{self.env_id} env_configs[{i}]") if o else self.config
                for i, o in enumerate(self._env_overrides)
            ]

    @property
    def env_configs(self) -> tuple:
        """The config of every env (the shared one with that env's ``env_configs`` overrides)."""
        return tuple(self._configs)

    # -- seeding --------------------------------------------------------------------------------
    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """Every env's random generator (an env never seeded gets a randomly seeded one)."""
        return tuple(self._rng(i) for i in range(self.num_envs))

    @property
    def np_random_seed(self) -> tuple[int, ...]:
        self.np_random  # noqa: B018 - create missing generators
        return tuple(self._seeds)

    def _rng(self, i: int) -> np.random.Generator:
        """Env ``i``'s generator, made from its pending seed on first use (an env that never draws costs
        nothing; the draws are those of a generator made at seeding time)."""
        if self._rngs[i] is None:
            self._rngs[i], self._seeds[i] = seeding.np_random(self._seeds[i])
        return self._rngs[i]

    def _generators(self, idx) -> _LazyGenerators:
        return _LazyGenerators(self._rng, idx)

    def _step_generators(self, sl: slice) -> _LazyGenerators:
        """Generators of the envs in ``sl`` for a step. An env waiting for its next-step autoreset is
        stepped only to be discarded: it draws from a scratch generator, so its own stream stays that
        of its single env."""
        pending = self._autoreset

        def make(i):
            return self._scratch if pending[i] else self._rng(i)

        return _LazyGenerators(make, range(sl.start, sl.stop))

    def _seed(self, seed):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed list must have one seed per env ({self.num_envs}), got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is None:
                continue  # keep env i's generator (or its pending seed)
            if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
                raise ValueError(f"seeds must be non-negative integers or None, got {s!r} for env {i}")
            self._rngs[i], self._seeds[i] = None, int(s)

    # -- gym API --------------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every env (or those in ``options["reset_mask"]``); returns ``(observations, infos)``."""
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"reset options must be a dict, got {options!r}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is not None:
            mask = to_numpy(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got {mask!r}")
            if not mask.any():
                raise ValueError("options['reset_mask'] must mark at least one env")
            if self._chunks is None:
                raise RuntimeError("call reset() without reset_mask before resetting selected envs")
        if options:
            bad = sorted(self.env_cls.space_keys & set(options))
            if bad:
                raise ValueError(f"reset options cannot change {bad}: they fix the spaces; pass them to make_vec")
            self.config = from_overrides(self.env_cls.config_cls, self.config, options, where=self.env_id)
            self.model = self.env_cls.model_cls(self.config, device=self.model.device, dtype=self.model.dtype)
            self._build_configs()
            self._init_render()  # trail_length / render_size may have changed
        self._seed(seed)
        if mask is None:
            idx = np.arange(self.num_envs)
            fresh = self.model.reset_many(self._generators(idx), self._configs)
            self._chunks = [fresh.index(sl) for sl in self._slices]
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            idx = np.flatnonzero(mask)
            self._reset_envs(idx)
        self._autoreset[idx] = False
        self._record_trail(idx)
        metrics = self._metrics()
        zeros = self._b.zeros(self.num_envs)
        return self._observe(), self._infos(metrics, zeros, self._b.zeros(self.num_envs, "bool"), self._b.asarray(mask))

    def step(self, actions):
        """Step every env; returns ``(observations, rewards, terminations, truncations, infos)``."""
        if self._chunks is None:
            raise RuntimeError("call reset() before step()")
        a = self._check_actions(actions)
        N, b = self.num_envs, self._b
        rewards, terminated, truncated = b.zeros(N), b.zeros(N, "bool"), b.zeros(N, "bool")
        metrics: dict = {}
        new_chunks = []
        for sl, chunk in zip(self._slices, self._chunks):
            chunk, r, term, trunc, m = self.model.step(chunk, a[sl], self._step_generators(sl))
            if self.max_episode_steps is not None:
                trunc = trunc | (chunk.step >= self.max_episode_steps)
            new_chunks.append(chunk)
            rewards[sl], terminated[sl], truncated[sl] = r, term, trunc
            _scatter(metrics, m, sl, N, b)
        self._chunks = new_chunks

        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            restart = np.flatnonzero(self._autoreset)
            if len(restart):
                self._reset_envs(restart)
                _scatter(metrics, self.model.metrics(self._gather(restart)), b.index(restart), N, b, reset=True)
                t_idx = b.index(restart)
                rewards[t_idx], terminated[t_idx], truncated[t_idx] = 0.0, False, False
            obs = self._observe()
            done = terminated | truncated
            self._autoreset = to_numpy(done)
            self._record_trail(restart)
            infos = self._infos(metrics, rewards, done, None)
        else:  # SAME_STEP
            obs = self._observe()
            done = terminated | truncated
            idx = np.flatnonzero(to_numpy(done))
            infos = {}
            if len(idx):
                final_info = self._infos(metrics, rewards, done, done)
                final_obs = np.full(N, None, dtype=object)
                for i in idx:
                    final_obs[i] = _row(obs, i)
                # The ended envs restart now: their observation and info are the reset's (reward terms 0).
                self._reset_envs(idx)
                t_idx = b.index(idx)
                _scatter(metrics, self.model.metrics(self._gather(idx)), t_idx, N, b, reset=True)
                fresh = self.model.observe(self._gather(idx))
                if isinstance(obs, dict):
                    for k in obs:
                        obs[k][t_idx] = fresh[k]
                else:
                    obs[t_idx] = fresh
                info_rewards = b.copy(rewards)
                info_rewards[t_idx] = 0.0
                ended = to_numpy(done)
                infos = {"final_obs": final_obs, "_final_obs": ended.copy(), "final_info": final_info, "_final_info": ended.copy()}
                infos.update(self._infos(metrics, info_rewards, b.zeros(N, "bool"), None))
            else:
                infos = self._infos(metrics, rewards, done, None)
            self._record_trail(idx)
        return obs, rewards, terminated, truncated, infos

    def render(self):
        """``rgb_array``: a tuple of ``num_envs`` frames, as the single env draws them."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to make_vec")
            return None
        if self._chunks is None:
            raise RuntimeError("call reset() before render()")
        if self._viewer is None:
            self._viewer = self.env_cls.make_viewer(self.config, "rgb_array")
        state = self._gather(np.arange(self.num_envs)).to_numpy()
        L = len(self._trail)
        frames = []
        for i in range(self.num_envs):
            k = int(self._trail_count[i])
            trail = self._trail[(self._trail_at - k + np.arange(k)) % L, i]
            frames.append(self.env_cls.draw(self._viewer, self.model, state.index(i), trail))
        return tuple(frames)

    def close_extras(self, **kwargs):
        self._chunks = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    # -- internals ------------------------------------------------------------------------------
    def _record_trail(self, restarted):
        """Append every env's position to the render trail; envs in ``restarted`` start a new trail."""
        if self.render_mode is None:
            return
        L = len(self._trail)
        self._trail[self._trail_at] = np.concatenate([to_numpy(self.env_cls.trail_points(c)) for c in self._chunks])
        self._trail_at = (self._trail_at + 1) % L
        self._trail_count = np.minimum(self._trail_count + 1, L)
        self._trail_count[restarted] = 1

    def _check_actions(self, actions):
        return check_action("actions", actions, self.action_space.shape, self._b, batched=True)

    def _reset_envs(self, idx: np.ndarray):
        """Fresh episodes for envs ``idx`` (sorted), each from its own generator and config."""
        fresh = self.model.reset_many(self._generators(idx), [self._configs[i] for i in idx])
        C = self.chunk_size
        chunk_of = idx // C
        for c in np.unique(chunk_of):
            sel = np.flatnonzero(chunk_of == c)
            self._chunks[c].assign(self._b.index(idx[sel] - c * C), fresh, self._b.index(sel))

    def _observe(self, observe=None):
        """Every env's observation, by ``observe(state)`` (default the model's)."""
        parts = [(observe or self.model.observe)(c) for c in self._chunks]
        if isinstance(parts[0], dict):
            return {k: self._b.cat([p[k] for p in parts]) for k in parts[0]}
        return self._b.cat(parts)

    def _gather(self, idx):
        """The state of envs ``idx`` as one batch (copies)."""
        C = self.chunk_size
        chunk_of = idx // C
        parts = [self._chunks[c].index(self._b.index(idx[chunk_of == c] - c * C)) for c in np.unique(chunk_of)]
        return type(parts[0]).concat(parts, self._b)

    def _metrics(self) -> dict:
        metrics: dict = {}
        for sl, c in zip(self._slices, self._chunks):
            _scatter(metrics, self.model.metrics(c), sl, self.num_envs, self._b)
        return metrics

    def _infos(self, metrics: dict, rewards, done, mask) -> dict:
        """Infos in ``SyncVectorEnv``'s layout: every key of the single env's info with a ``_key`` mask;
        ``mask`` (``None``: every env) selects the envs that report."""
        b = self._b
        rows = b.ones_bool(self.num_envs) if mask is None else mask
        return _layout(self.env_cls.batch_info(self.config, metrics, rewards, done), rows, b, every=mask is None)

    def __repr__(self) -> str:
        dev = "numpy" if self.device is None else f"torch {self.device}"
        return f"{type(self).__name__}({self.env_id}, num_envs={self.num_envs}, {dev}, {self.model.dtype})"


def _scatter(out: dict, part: dict, rows, n: int, b: Backend, reset: bool = False):
    """Write batched metrics ``part`` into rows ``rows`` of ``out`` (arrays of ``n`` made on first use;
    nested dicts recurse; float64 unless bool). ``reset``: ``part`` are the metrics of fresh episodes,
    so entries of ``out`` that ``part`` lacks (per-step terms, e.g. reward terms) are zeroed there."""
    torch = b.is_torch
    every = isinstance(rows, slice) and not rows.start and rows.stop == n and rows.step in (None, 1)
    for k, v in part.items():
        if isinstance(v, dict):
            _scatter(out.setdefault(k, {}), v, rows, n, b, reset)
            continue
        dst = out.get(k)
        if dst is None:
            dtype = "bool" if _is_bool(v) else "float64"
            if every and len(v) == n:  # the whole array at once: a copy in its dtype
                out[k] = b.copy(b.asarray(v, dtype)) if torch else np.array(to_numpy(v), dtype=dtype)
                continue
            dst = out[k] = b.zeros(n, dtype)
        dst[rows] = v if not torch else b.asarray(v, str(dst.dtype).removeprefix("torch."))
    if reset:
        for k in set(out) - set(part):
            if isinstance(out[k], dict):
                _scatter(out[k], {}, rows, n, b, reset)
            else:
                out[k][rows] = 0


def _layout(info: dict, rows, b: Backend, every: bool = False) -> dict:
    """A batched info dict in ``SyncVectorEnv``'s layout for the reporting ``rows``: values zeroed
    elsewhere, a ``_key`` mask per key; a :class:`Masked` entry reports where its mask also holds.
    ``every``: ``rows`` holds for every env (values are copied as they are)."""
    out: dict = {}
    for k, v in info.items():
        if isinstance(v, dict):
            out[k], out[f"_{k}"] = _layout(v, rows, b, every), b.copy(rows)
            continue
        m, all_rows = rows, every
        if isinstance(v, Masked):
            m = rows & b.asarray(v.mask, "bool")
            if not bool(m.any()):
                continue  # no env reports it: SyncVectorEnv has no such key
            v, all_rows = v.values, False
        is_bool = _is_bool(v)
        if all_rows and not b.is_torch:  # a float64 (bool) copy of the values: no mask pass
            out[k], out[f"_{k}"] = np.array(to_numpy(v), dtype=bool if is_bool else np.float64), m.copy()
            continue
        v = b.asarray(v, "bool" if is_bool else "float64")
        out[k], out[f"_{k}"] = b.copy(v) if all_rows else b.where(m, v, False if is_bool else 0.0), b.copy(m)
    return out


def _is_bool(v) -> bool:
    """Whether ``v`` is a bool array or tensor."""
    dt = getattr(v, "dtype", None)
    return dt == np.bool_ if isinstance(dt, np.dtype) else str(dt) == "torch.bool"


def _row(obs, i):
    if isinstance(obs, dict):
        return {k: Backend.copy(v[i]) for k, v in obs.items()}
    return Backend.copy(obs[i])
