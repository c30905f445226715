"""Wrappers that hold an episode against a certificate.

- :class:`OracleGap` / :class:`VectorOracleGap` (``ClarityPerceive-v0``, ``ClarityPerceiveDubins-v0`` and
  their random-start variants): at each reset ``V*(x0, q0) = V(0, x0, q0)``, the largest clarity
  reachable at ``T`` (paper Sec. III, eq. HJB), from the cached oracle solve of the env's config; at the
  episode's end ``info`` reports ``oracle_value``, ``q_final = q(T)`` and ``gap = 1 - q(T) / V*``.
- :class:`LandingShield` / :class:`VecLandingShield` (``ClarityLanding-v0``): the clarity HOCBF-QP of
  Sec. IV-D (:class:`clarity_gym.envs.landing.cbf.ActionShield`) applied to every action, as an action
  wrapper of a single env or of an SB3 ``VecEnv`` (training with the shield in the loop); ``info`` counts
  the interventions and infeasible steps.
- :class:`EnergyReturn` (``ClarityPersistent-v0``): the energy filter
  (:class:`clarity_gym.envs.coverage.energy.EnergyFilter`) applied to every action from the env's exact
  state, so a return to a station stays possible; ``info`` counts the interventions.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper

from .batching import batch_obs

__all__ = ["EnergyReturn", "LandingShield", "OracleGap", "OracleLookup", "VecLandingShield", "VectorEnergyReturn",
           "VectorOracleGap", "gap"]


def gap(q_final, oracle_value):
    """``1 - q(T) / V*`` (0 where ``V* <= 0``: nothing was reachable, nothing was missed)."""
    q, v = np.asarray(q_final, np.float64), np.asarray(oracle_value, np.float64)
    return np.where(v > 0, 1.0 - q / np.where(v > 0, v, 1.0), 0.0)


class OracleLookup:
    """``V*(x0, q0) = V(0, x0, q0)`` for a ``ClarityPerceive`` config: the value of
    :func:`clarity_gym.oracle.solve_task` (cached on disk, keyed by every parameter of the solve), solved or
    loaded again whenever the config's solve parameters change, so a value from another config is never
    used.

    ``value_function``: use this solve (its dynamics, sensor, ``Q``, horizon and domain must be the
    config's, else ``ValueError``); otherwise ``state_shape``, ``q_points``, ``settings``,
    ``controls_per_axis``, ``cache``, ``cache_dir``, ``progress`` are :func:`~clarity_gym.oracle.solve_task`'s.
    """

    def __init__(self, value_function=None, *, state_shape=None, q_points=None, settings=None,
                 controls_per_axis: int = 3, cache: bool = True, cache_dir=None, progress: bool | None = False):
        self.given = value_function
        self.solve_kwargs = dict(state_shape=state_shape, q_points=q_points, settings=settings,
                                 controls_per_axis=controls_per_axis)
        self.cache_kwargs = dict(cache=cache, cache_dir=cache_dir, progress=progress)
        self._key = self._vf = None

    def value_function(self, config):
        """The oracle's :class:`~clarity_gym.oracle.ValueFunction` for ``config``."""
        from .oracle import solve_params
        from .oracle.tasks import make_problem, oracle_grid, oracle_settings, solve_task

        if self.given is not None:
            if self._key is not config:
                _check_same_task(self.given, config)
                self._key = config
            return self.given
        kw = self.solve_kwargs
        grid = oracle_grid(config, kw["state_shape"], kw["q_points"])
        key = solve_params(make_problem(config, kw["controls_per_axis"]), grid, config.horizon,
                           oracle_settings(config, grid, kw["settings"]))
        if key != self._key:
            self._vf = solve_task(config, **kw, **self.cache_kwargs)
            self._key = key
        return self._vf

    def __call__(self, config, x, q) -> np.ndarray:
        """``V(0, x, q)`` for states ``x (B, n)`` and clarities ``q (B,)``."""
        return np.asarray(self.value_function(config).value(0.0, np.asarray(x, np.float64), np.asarray(q, np.float64)))


def _check_same_task(vf, config):
    from .oracle.problem import fingerprint
    from .oracle.tasks import make_problem

    p = make_problem(config)
    mine = (fingerprint(p.dynamics), fingerprint(p.sensor), fingerprint(float(p.Q)), repr(float(config.horizon)),
            fingerprint([tuple(b) for b in config.bounds]))
    theirs = (fingerprint(vf.problem.dynamics), fingerprint(vf.problem.sensor), fingerprint(float(vf.problem.Q)),
              repr(float(vf.horizon)), fingerprint([tuple(b) for b in vf.grid.state_bounds[:2]]))
    if mine != theirs:
        raise ValueError("value_function was solved for another task than this env's config (dynamics, sensor, Q, "
                         "horizon or domain differ)")


def _check_perceive(env):
    from .envs.perceive import PerceiveConfig

    if not isinstance(getattr(env.unwrapped, "config", None), PerceiveConfig):
        raise ValueError(f"OracleGap needs a ClarityPerceive env (a PerceiveConfig), got {env.unwrapped!r}")


class OracleGap(gym.Wrapper):
    """A ``ClarityPerceive`` env whose ``info`` carries ``oracle_value`` (``V*(x0, q0)`` of the episode,
    every step) and, at the step that ends the episode, ``q_final`` and ``gap = 1 - q(T) / V*``.

    ``V*`` is looked up at the true start state (``env.unwrapped.state``); keyword arguments are
    :class:`OracleLookup`'s (e.g. ``state_shape=(41, 41), q_points=11`` for a small grid). A grid value can
    lie slightly below what a path reaches, so a gap can be slightly negative.
    """

    def __init__(self, env: gym.Env, **lookup):
        super().__init__(env)
        _check_perceive(env)
        self.lookup = lookup.pop("lookup", None) or OracleLookup(**lookup)
        self.oracle_value = float("nan")

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        st = self.env.unwrapped.state
        self.oracle_value = float(self.lookup(self.env.unwrapped.config, st.x, st.q)[0])
        return obs, {**info, "oracle_value": self.oracle_value}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "oracle_value": self.oracle_value}
        if terminated or truncated:
            q = float(self.env.unwrapped.state.q[0])
            info.update(q_final=q, gap=float(gap(q, self.oracle_value)))
        return obs, reward, terminated, truncated, info


class VectorOracleGap(VectorWrapper):
    """:class:`OracleGap` for the native vector env (``gym.make_vec(..., vectorization_mode=
    "vector_entry_point")``), in both autoreset modes: ``infos["oracle_value"]`` every step (the new
    episode's after an autoreset); ``q_final`` and ``gap`` (with their ``_key`` masks) in the rows whose
    episode ended, in ``infos`` (``NEXT_STEP``) or ``infos["final_info"]`` (``SAME_STEP``, with that
    episode's ``oracle_value``)."""

    def __init__(self, env, **lookup):
        super().__init__(env)
        _check_perceive(env)
        self.lookup = lookup.pop("lookup", None) or OracleLookup(**lookup)
        self.oracle_value = np.full(self.num_envs, np.nan)
        self._pending = np.zeros(self.num_envs, bool)

    def _look_up(self, rows):
        st = self.env.unwrapped.state
        self.oracle_value[rows] = self.lookup(self.env.unwrapped.config, st.x[rows], st.q[rows])

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        mask = (options or {}).get("reset_mask")
        rows = np.arange(self.num_envs) if mask is None else np.flatnonzero(np.asarray(mask))
        self._look_up(rows)
        self._pending[rows] = False
        return obs, {**infos, "oracle_value": self.oracle_value.copy(), "_oracle_value": np.ones(self.num_envs, bool)}

    def step(self, actions):
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        done = np.asarray(terminated) | np.asarray(truncated)
        infos = dict(infos)
        every = np.ones(self.num_envs, bool)
        if self.env.unwrapped.autoreset_mode == AutoresetMode.SAME_STEP:
            if done.any():
                final = dict(infos["final_info"])
                v = self.oracle_value.copy()
                q = np.where(done, np.asarray(final["q"], np.float64), 0.0)
                final.update(oracle_value=np.where(done, v, 0.0), _oracle_value=done.copy(), q_final=q,
                             _q_final=done.copy(), gap=np.where(done, gap(q, v), 0.0), _gap=done.copy())
                infos["final_info"] = final
                self._look_up(np.flatnonzero(done))
        else:
            if self._pending.any():
                self._look_up(np.flatnonzero(self._pending))
            if done.any():
                q = np.where(done, self.env.unwrapped.state.q, 0.0)
                infos.update(q_final=q, _q_final=done.copy(), gap=np.where(done, gap(q, self.oracle_value), 0.0),
                             _gap=done.copy())
            self._pending = done
        infos.update(oracle_value=self.oracle_value.copy(), _oracle_value=every)
        return obs, rewards, terminated, truncated, infos


# ------------------------------------------------------------------------------------- landing shield
def _landing_config(env_or_config):
    from .envs.landing import LandingConfig

    cfg = getattr(env_or_config, "config", env_or_config)
    if not isinstance(cfg, LandingConfig):
        raise ValueError(f"the landing shield needs a ClarityLanding env (a LandingConfig), got {type(cfg).__name__}")
    return cfg


class LandingShield(gym.Wrapper):
    """``ClarityLanding-v0`` with every action passed through the clarity HOCBF-QP
    (:class:`~clarity_gym.envs.landing.cbf.ActionShield`, keyword arguments ``alpha1``, ``alpha2``,
    ``margin``, ``tilt_limit``), evaluated at the observation the action answers, exactly as the
    ``cbf-qp:nominal=...`` policy filters its nominal input.

    ``info`` adds ``shield_status`` (index into :data:`~clarity_gym.envs.landing.cbf.QP_STATUS`),
    ``intervened`` (the filter changed the input this step), and the episode's running counts
    ``interventions`` and ``infeasible_steps``.
    """

    def __init__(self, env: gym.Env, **cbf):
        super().__init__(env)
        from .envs.landing.cbf import ActionShield

        self._cbf = cbf
        self.shield = ActionShield(_landing_config(env.unwrapped), **cbf)
        self._batch = lambda obs: batch_obs(obs, self.observation_space)
        self._obs = None
        self.interventions = self.infeasible_steps = 0

    def reset(self, **kwargs):
        from .envs.landing.cbf import ActionShield

        obs, info = self.env.reset(**kwargs)
        if kwargs.get("options"):  # the task may have changed (e.g. Q, R1): the shield follows it
            self.shield = ActionShield(_landing_config(self.env.unwrapped), **self._cbf)
        self._obs = obs
        self.interventions = self.infeasible_steps = 0
        return obs, {**info, **self._counts(), "shield_status": 0.0, "intervened": False}

    def _counts(self):
        return {"interventions": float(self.interventions), "infeasible_steps": float(self.infeasible_steps)}

    def step(self, action):
        safe, info = self.shield.filter(self._batch(self._obs), np.asarray(action)[None])
        changed = bool(info["changed"][0])
        self.interventions += changed
        self.infeasible_steps += bool(info["infeasible"][0])
        obs, reward, terminated, truncated, env_info = self.env.step(safe[0])
        self._obs = obs
        return obs, reward, terminated, truncated, {**env_info, **self._counts(),
                                                     "shield_status": float(info["status"][0]), "intervened": changed}


def VecLandingShield(venv, **cbf):
    """An SB3 ``VecEnv`` wrapper (``ClarityLanding-v0``) filtering every action by
    :class:`~clarity_gym.envs.landing.cbf.ActionShield` at the observation it answers (the rollout buffer
    keeps the policy's own actions: the policy learns in the shielded task). Each step's infos carry
    ``intervened`` and ``shield_status``; ``counts`` totals the QP outcomes."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    from .envs.landing.cbf import QP_STATUS, ActionShield

    class _VecLandingShield(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self.shield = ActionShield(_landing_config(venv.get_attr("config")[0]), **cbf)
            self.counts = np.zeros(len(QP_STATUS), np.int64)
            self._obs = None
            self._changed = self._status = None

        def reset(self):
            self._obs = self.venv.reset()
            return self._obs

        def step_async(self, actions):
            safe, info = self.shield.filter(self._obs, actions)
            self._changed, self._status = info["changed"], info["status"]
            np.add.at(self.counts, info["status"], 1)
            self.venv.step_async(safe)

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            self._obs = obs
            for i, inf in enumerate(infos):
                inf["intervened"] = bool(self._changed[i])
                inf["shield_status"] = int(self._status[i])
            return obs, rewards, dones, infos

    return _VecLandingShield(venv)



def __getattr__(name):  # VectorEnergyReturn lives with the filter it applies (imported on first use)
    if name == "VectorEnergyReturn":
        from .envs.coverage.energy import VectorEnergyReturn

        return VectorEnergyReturn
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class EnergyReturn(gym.Wrapper):
    """``ClarityPersistent-v0`` (any env whose model has a battery) with every action passed through the
    energy filter (:class:`~clarity_gym.envs.coverage.energy.EnergyFilter`; keyword arguments ``margin``,
    ``full``), evaluated on the env's own float64 state: the nominal action is kept while the return
    inequality holds at the next step, else the robot flies to the nearest station and charges until full.
    Usable in training (the learner acts, the filter guards).

    ``info`` adds ``energy_intervened`` (the filter replaced the action this step), ``energy_returning``
    (flying home or charging after this step) and the episode's running count ``energy_interventions``.
    """

    def __init__(self, env: gym.Env, *, margin: float | None = None, full: float = 1.0):
        super().__init__(env)
        self._kw = dict(margin=margin, full=full)
        self._make()
        self._returning = None
        self.interventions = 0

    def _make(self):
        from .envs.coverage.energy import EnergyFilter

        model = getattr(self.env.unwrapped, "model", None)
        if getattr(model, "battery", None) is None:
            raise ValueError(f"EnergyReturn needs an env with a battery (ClarityPersistent-v0), got "
                             f"{type(self.env.unwrapped).__name__}")
        self.filter = EnergyFilter(model, **self._kw)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if kwargs.get("options"):  # the task may have changed: the filter follows its model
            self._make()
        self._returning = np.zeros((1, self.filter.N), bool)
        self.interventions = 0
        return obs, {**info, "energy_intervened": False, "energy_returning": False, "energy_interventions": 0.0}

    def step(self, action):
        from .envs.base import check_action

        state = self.env.unwrapped.state
        if state is None or self._returning is None:
            raise RuntimeError("call reset() before step()")
        a = check_action("action", action, self.action_space.shape)
        safe, self._returning, hit = self.filter.filter(state.x, state.soc, a[None], self._returning)
        changed = bool(hit.any())
        self.interventions += changed
        obs, reward, terminated, truncated, info = self.env.step(safe[0].reshape(self.action_space.shape))
        return obs, reward, terminated, truncated, {**info, "energy_intervened": changed,
                                                     "energy_returning": bool(self._returning.any()),
                                                     "energy_interventions": float(self.interventions)}
