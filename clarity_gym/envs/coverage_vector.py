"""Native batched ``ClarityCoverage-v0``: ``num_envs`` copies stepped together on one leading batch axis.

``gym.make_vec("ClarityCoverage-v0", num_envs=N, **config)`` returns :class:`ClarityCoverageVectorEnv`.
It runs the same functional core as the single env (:class:`~clarity_gym.envs.coverage.CoverageModel`:
one ``step`` over a ``(B, nx, ny)`` batch of clarity maps), so for the same seeds and actions its
observations, rewards, terminations, truncations and infos are those of ``N`` single envs in a
``SyncVectorEnv`` (bitwise with ``dtype="float64"``; to float32 rounding with the default float32 maps).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .._backend import to_numpy
from ..config import from_overrides
from .coverage import RESET_KEYS, SPACE_KEYS, ClarityCoverageEnv, CoverageConfig, CoverageModel, CoverageState

__all__ = ["ClarityCoverageVectorEnv"]

_STATE_FIELDS = tuple(f.name for f in dataclasses.fields(CoverageState))


class _LazyGenerators:
    """The generators of envs ``idx`` as a sequence, each made only when indexed."""

    def __init__(self, make, idx):
        self._make, self._idx = make, idx

    def __len__(self):
        return len(self._idx)

    def __getitem__(self, j):
        return self._make(int(self._idx[j]))


class ClarityCoverageVectorEnv(VectorEnv):
    """``num_envs`` coverage tasks (see :class:`~clarity_gym.envs.coverage.ClarityCoverageEnv`) in one batch.

    ## Spaces and returns
    ``single_observation_space`` / ``single_action_space`` are the single env's; ``observation_space`` and
    ``action_space`` are them batched (``Dict(state: (N, 2), clarity: (N, nx*ny), target: (N, nx*ny))``,
    ``Box(-1, 1, (N, 2))``). ``step`` returns float64 rewards and bool flags of shape ``(N,)``; infos hold
    the single env's keys (``mean_deficit``, ``mean_error``, ``fraction_at_target``, ``t``, ``rewards``)
    as ``(N,)`` arrays with ``_key`` masks, in ``SyncVectorEnv``'s layout.

    ## Arguments
    ``ClarityCoverageVectorEnv(num_envs, config=None, *, device=None, dtype="float32",
    autoreset_mode=AutoresetMode.NEXT_STEP, env_configs=None, chunk_size=None, max_episode_steps=None,
    render_mode=None, **overrides)``; ``gym.make_vec("ClarityCoverage-v0", num_envs=N, ...)`` passes the
    same keywords.

    - ``config`` / ``overrides``: any field of :class:`~clarity_gym.envs.coverage.CoverageConfig`, shared
      by every env (validated; unknown keys raise ``ValueError``).
    - ``env_configs``: optional list of ``num_envs`` dicts of per-env overrides of the reset-time keys
      ``start``, ``heading``, ``target``, ``target_kwargs``, ``q0`` (e.g. a different target map per env).
    - ``device``: ``None`` (numpy arrays) or a torch device (``"cpu"``, ``"cuda"``, ...): the whole batch
      lives there and :meth:`reset` / :meth:`step` return torch tensors on it (observations, rewards,
      terminations, truncations and the info arrays); actions may be numpy arrays or tensors.
    - ``dtype``: float type of the clarity/target maps, ``"float32"`` (default, half the memory traffic)
      or ``"float64"`` (bitwise parity with the single env). Rewards and infos are float64 either way.
    - ``autoreset_mode``: ``NEXT_STEP`` (Gymnasium's default: the step after an episode ends returns the
      reset observation, zero reward and ``False`` flags, ignoring that env's action) or ``SAME_STEP``
      (the ending step returns the reset observation and puts the last one in ``infos["final_obs"]``,
      with ``infos["final_info"]``). ``metadata["autoreset_mode"]`` says which.
    - ``chunk_size``: envs per core call (numpy default 1024, which keeps every temporary map array
      small enough for the allocator to reuse; torch default: the whole batch).
    - ``max_episode_steps``: optional extra step limit (truncation), like ``gym.make``'s ``TimeLimit``.
    - ``render_mode``: ``None`` or ``"rgb_array"`` (:meth:`render` returns one frame per env).

    ## Seeding
    Every env has its own ``np.random.Generator``: ``reset(seed=s)`` seeds env ``i`` with ``s + i``
    (a list gives one seed per env, ``None`` entries keep that env's generator), exactly as
    ``SyncVectorEnv`` seeds its sub-envs, and autoresets draw from the same generators.

    ## Reset options
    Config keys (except ``grid_shape``, ``bounds``, ``dynamics``, ``obs_type``) change the shared config
    from that reset on, as in the single env; ``options["reset_mask"]`` (bool array of ``num_envs``) resets
    only the marked envs.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30, "autoreset_mode": AutoresetMode.NEXT_STEP}
    env_id = ClarityCoverageEnv.env_id

    def __init__(
        self,
        num_envs: int = 1,
        config: CoverageConfig | dict | None = None,
        *,
        device=None,
        dtype="float32",
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        env_configs: list[dict] | None = None,
        chunk_size: int | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **overrides,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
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
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
        if isinstance(config, CoverageConfig):
            base, extra = config, {}
        else:
            base, extra = CoverageConfig(), dict(config or {})
        self.config = from_overrides(CoverageConfig, base, {**extra, **overrides}, where=self.env_id)
        self.num_envs = int(num_envs)
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.render_mode = render_mode
        self._viewer = None
        self.max_episode_steps = max_episode_steps
        self._env_overrides = self._check_env_configs(env_configs)
        self.model = CoverageModel(self.config, device=device, dtype=dtype)
        self.device = self.model.device
        self._torch = self.device is not None
        if chunk_size is None:
            chunk_size = self.num_envs if self._torch else 1024
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
        self.chunk_size = int(min(chunk_size, self.num_envs))
        self._slices = [slice(i, min(i + self.chunk_size, self.num_envs)) for i in range(0, self.num_envs, self.chunk_size)]
        self._build_configs()

        self.single_observation_space = self.model.observation_space()
        self.single_action_space = self.model.action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._seeds: list[int | None] = [None] * self.num_envs
        self._chunks: list[CoverageState] | None = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._init_render()

    def _init_render(self):
        """Render state: a ring buffer of the last ``trail_length + 1`` positions of every env."""
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        if self.render_mode is not None:
            self._trail = np.zeros((self.config.trail_length + 1, self.num_envs, 2))
            self._trail_at = 0
            self._trail_count = np.zeros(self.num_envs, dtype=np.int64)

    # -- configuration --------------------------------------------------------------------------
    def _check_env_configs(self, env_configs):
        if env_configs is None:
            return None
        env_configs = list(env_configs)
        if len(env_configs) != self.num_envs:
            raise ValueError(f"env_configs must have one dict per env ({self.num_envs}), got {len(env_configs)}")
        for i, c in enumerate(env_configs):
            if not isinstance(c, dict):
                raise ValueError(f"env_configs[{i}] must be a dict of config overrides, got {c!r}")
            bad = sorted(set(c) - RESET_KEYS)
            if bad:
                raise ValueError(
                    f"env_configs[{i}] keys {bad} cannot differ between envs; per-env keys: {sorted(RESET_KEYS)}"
                )
        return [dict(c) for c in env_configs]

    def _build_configs(self):
        """Per-env configs: the shared config, or it with each env's reset-time overrides."""
        if self._env_overrides is None:
            self._configs = [self.config] * self.num_envs
        else:
            self._configs = [
                from_overrides(CoverageConfig, self.config, o, where=f"{self.env_id} env_configs[{i}]") if o else self.config
                for i, o in enumerate(self._env_overrides)
            ]

    @property
    def env_configs(self) -> tuple[CoverageConfig, ...]:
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
        """Env ``i``'s generator, created from its pending seed on first use.

        Generators are made lazily (a fixed start and a fixed target draw nothing), so seeding a large
        batch costs nothing until an env actually draws; the draws are those of a generator made at
        seeding time.
        """
        if self._rngs[i] is None:
            self._rngs[i], self._seeds[i] = seeding.np_random(self._seeds[i])
        return self._rngs[i]

    def _generators(self, idx) -> _LazyGenerators:
        return _LazyGenerators(self._rng, idx)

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
            bad = sorted(SPACE_KEYS & set(options))
            if bad:
                raise ValueError(f"reset options cannot change {bad}: they fix the spaces; pass them to make_vec")
            self.config = from_overrides(CoverageConfig, self.config, options, where=self.env_id)
            self.model = CoverageModel(self.config, device=self.model.device, dtype=self.model.dtype)
            self._build_configs()
            self._init_render()  # trail_length / render_size may have changed
        self._seed(seed)
        if mask is None:
            idx = np.arange(self.num_envs)
            fresh = self.model.reset_many(self._generators(range(self.num_envs)), self._configs)
            self._chunks = [fresh.index(sl) for sl in self._slices]
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            idx = np.flatnonzero(mask)
            self._reset_envs(idx)
        self._autoreset[idx] = False
        self._record_trail(idx)
        metrics = self._metrics()
        zeros = self._zeros(self.num_envs)
        return self._observe(), self._infos(metrics, zeros, mask)

    def step(self, actions):
        """Step every env; returns ``(observations, rewards, terminations, truncations, infos)``."""
        if self._chunks is None:
            raise RuntimeError("call reset() before step()")
        a = self._check_actions(actions)
        N, model = self.num_envs, self.model
        rewards, terminated, truncated = self._zeros(N), self._falses(N), self._falses(N)
        metrics: dict = {}
        new_chunks = []
        for sl, chunk in zip(self._slices, self._chunks):
            chunk, r, term, trunc, m = model.step(chunk, a[sl])
            if self.max_episode_steps is not None:
                trunc = trunc | (chunk.step >= self.max_episode_steps)
            new_chunks.append(chunk)
            rewards[sl], terminated[sl], truncated[sl] = r, term, trunc
            for k, v in m.items():
                if k not in metrics:
                    metrics[k] = self._zeros(N)
                metrics[k][sl] = v
        self._chunks = new_chunks

        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            restart = np.flatnonzero(self._autoreset)
            if len(restart):
                self._reset_envs(restart)
                self._scatter_metrics(metrics, restart)
                t_idx = self._index(restart)
                rewards[t_idx], terminated[t_idx], truncated[t_idx] = 0.0, False, False
            obs = self._observe()
            done = to_numpy(terminated | truncated)
            self._autoreset = done
            self._record_trail(restart)
            infos = self._infos(metrics, rewards, None)
        else:  # SAME_STEP
            obs = self._observe()
            done = to_numpy(terminated | truncated)
            idx = np.flatnonzero(done)
            infos = {}
            if len(idx):
                final_info = self._infos(metrics, rewards, done)
                final_obs = np.full(N, None, dtype=object)
                for i in idx:
                    final_obs[i] = {k: v[i].clone() if self._torch else v[i].copy() for k, v in obs.items()}
                # The ended envs restart now: their observation and info are the reset's (reward term 0).
                self._reset_envs(idx)
                self._scatter_metrics(metrics, idx)
                fresh = self._observe_envs(idx)
                t_idx = self._index(idx)
                for k in obs:
                    obs[k][t_idx] = fresh[k]
                info_rewards = rewards.clone() if self._torch else rewards.copy()
                info_rewards[t_idx] = 0.0
                infos = {"final_obs": final_obs, "_final_obs": done.copy(), "final_info": final_info, "_final_info": done.copy()}
                infos.update(self._infos(metrics, info_rewards, None))
            else:
                infos = self._infos(metrics, rewards, None)
            self._record_trail(idx)
        return obs, rewards, terminated, truncated, infos

    def render(self):
        """``rgb_array``: a tuple of ``num_envs`` frames ``(render_size, render_size, 3)``, as the single
        env draws them (clarity heat-map, target outlines, robot, footprint, trail)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to make_vec")
            return None
        if self._chunks is None:
            raise RuntimeError("call reset() before render()")
        from .rendering import CoverageViewer

        if self._viewer is None:
            self._viewer = CoverageViewer(self.config.render_size, "rgb_array", self.metadata["render_fps"])
        state = self._gather(np.arange(self.num_envs))
        x, q, qt = (to_numpy(getattr(state, f)) for f in ("x", "q", "q_target"))
        L = len(self._trail)
        frames = []
        for i in range(self.num_envs):
            k = int(self._trail_count[i])
            trail = self._trail[(self._trail_at - k + np.arange(k)) % L, i]
            frames.append(self._viewer.draw(self.model.grid, q[i], qt[i], x[i], self.config.footprint_radius, trail))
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
        self._trail[self._trail_at] = np.concatenate([to_numpy(c.x[:, :2]) for c in self._chunks])
        self._trail_at = (self._trail_at + 1) % L
        self._trail_count = np.minimum(self._trail_count + 1, L)
        self._trail_count[restarted] = 1

    def _check_actions(self, actions):
        shape = self.action_space.shape
        if self._torch:
            torch = self.model.xp
            a = torch.as_tensor(actions, dtype=torch.float64, device=self.device)
            if tuple(a.shape) != shape:
                raise ValueError(f"actions must have shape {shape}, got {tuple(a.shape)}")
            if not bool(torch.isfinite(a).all()):
                raise ValueError(f"actions must be finite, got {actions!r}")
            return a
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {a.shape}")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a).all(axis=-1))
            raise ValueError(f"actions must be finite; envs {bad.tolist()} got {a[bad].tolist()}")
        return a

    def _reset_envs(self, idx: np.ndarray):
        """Fresh episodes for envs ``idx`` (sorted), each from its own generator and config."""
        fresh = self.model.reset_many(self._generators(idx), [self._configs[i] for i in idx])
        C = self.chunk_size
        chunk_of = idx // C
        for c in np.unique(chunk_of):
            sel = np.flatnonzero(chunk_of == c)
            rows, src = self._index(idx[sel] - c * C), self._index(sel)
            chunk = self._chunks[c]
            for f in _STATE_FIELDS:
                getattr(chunk, f)[rows] = getattr(fresh, f)[src]

    def _observe(self) -> dict:
        parts = [self.model.observe(c) for c in self._chunks]
        if len(parts) == 1:
            return parts[0]
        cat = self.model.xp.cat if self._torch else np.concatenate
        return {k: cat([p[k] for p in parts]) for k in parts[0]}

    def _observe_envs(self, idx) -> dict:
        return self.model.observe(self._gather(idx))

    def _gather(self, idx) -> CoverageState:
        """The state of envs ``idx`` as one batch (copies)."""
        C = self.chunk_size
        chunk_of = idx // C
        parts = [self._chunks[c].index(self._index(idx[chunk_of == c] - c * C)) for c in np.unique(chunk_of)]
        if len(parts) == 1:
            return parts[0]
        cat = self.model.xp.cat if self._torch else np.concatenate
        return CoverageState(*(cat([getattr(p, f) for p in parts]) for f in _STATE_FIELDS))

    def _metrics(self) -> dict:
        parts = [self.model.metrics(c) for c in self._chunks]
        cat = self.model.xp.cat if self._torch else np.concatenate
        return {k: cat([self._as_float64(p[k]) for p in parts]) for k in parts[0]}

    def _scatter_metrics(self, metrics: dict, idx):
        m = self.model.metrics(self._gather(idx))
        t_idx = self._index(idx)
        for k, v in m.items():
            metrics[k][t_idx] = v

    def _infos(self, metrics: dict, rewards, mask) -> dict:
        """Infos in ``SyncVectorEnv``'s layout: every key of the single env's info, with ``_key`` masks."""
        N = self.num_envs
        if mask is None:
            m = self.model.xp.ones(N, dtype=self.model.xp.bool, device=self.device) if self._torch else np.ones(N, dtype=bool)
        else:
            m = self.model.xp.as_tensor(mask, device=self.device) if self._torch else np.asarray(mask, dtype=bool)
        info: dict = {}
        for k, v in metrics.items():
            v = self._as_float64(v)
            if mask is not None:
                v = v * m  # zeros where the mask is False, like SyncVectorEnv's collated infos
            info[k], info[f"_{k}"] = v, m.clone() if self._torch else m.copy()
        rr = rewards if mask is None else rewards * m
        info["rewards"] = {"deficit_decrease": rr.clone() if self._torch else rr.copy(), "_deficit_decrease": m.clone() if self._torch else m.copy()}
        info["_rewards"] = m.clone() if self._torch else m.copy()
        return info

    def _as_float64(self, v):
        if self._torch:
            torch = self.model.xp
            return torch.as_tensor(v, dtype=torch.float64, device=self.device)
        return np.asarray(v, dtype=np.float64)

    def _zeros(self, n):
        if self._torch:
            return self.model.xp.zeros(n, dtype=self.model.xp.float64, device=self.device)
        return np.zeros(n)

    def _falses(self, n):
        if self._torch:
            return self.model.xp.zeros(n, dtype=self.model.xp.bool, device=self.device)
        return np.zeros(n, dtype=bool)

    def _index(self, idx):
        return self.model.xp.as_tensor(idx, device=self.device) if self._torch else idx

    def __repr__(self) -> str:
        dev = "numpy" if self.device is None else f"torch {self.device}"
        return f"{type(self).__name__}({self.env_id}, num_envs={self.num_envs}, {dev}, {self.model.dtype})"
