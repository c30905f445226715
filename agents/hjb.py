"""The HJB-optimal controller of the paper's Fig. 3 (eq. hjb_u) for ``ClarityPerceive-v0`` and
``ClarityPerceiveDubins-v0``: ``u = argmax_u dV/dx f(x, u)`` from the perceivability oracle's value.

The value function is solved once for the env's config (:func:`clarity_gym.oracle.solve_task`, cached
on disk, so a second policy for the same task loads it in well under a second).
"""

from __future__ import annotations

import numpy as np

from clarity_gym.dynamics import wrap_angle
from clarity_gym.envs.perceive import PerceiveConfig
from clarity_gym.oracle import SolverSettings, ValueFunction, check_depth, solve_task

from .options import parse_options
from .base import Policy, wrong_env

__all__ = ["HJBPolicy", "make_hjb"]


class HJBPolicy(Policy):
    """Drive with the optimal control of the oracle's value ``V(t, x, q)`` (stateless).

    The observation's ``state``, ``clarity`` and ``time_to_go`` give ``(t, x, q)``; the control is the
    first control of the best sequence of ``lookahead`` (default 2) controls from the oracle's fixed control
    grid (not its per-state hold controls), each held for the solver's ``dt``, scored by ``V`` at the end
    (:meth:`~clarity_gym.oracle.ValueFunction.optimal_control`), returned as a normalised action. A
    two-step lookahead keeps the Dubins boat inside the sensing square's edge, where a one-step argmax on
    the interpolated ``V`` rides just outside it (Fig. 3: closed-loop q(T) 0.740 against 0.701).

    With ``beam = K > 0`` it plans instead: at the first step of an episode (and whenever the observed state
    leaves the plan, e.g. after a disturbance) a beam search of width ``K`` over control sequences held the
    env's ``dt`` each, to the horizon, scored by ``V`` (:meth:`~clarity_gym.oracle.ValueFunction.plan`),
    whose controls it then replays. The plan is played with the env's own model of a step, so the env
    reaches the planned clarity (Fig. 3's Dubins boat: q(T) 0.748 at ``beam=1000``, above V = 0.746).

    Keyword arguments: ``value_function`` (use this solve instead of solving), ``state_shape`` and
    ``q_points`` (oracle grid; defaults per vehicle in :data:`clarity_gym.oracle.tasks.DEFAULT_ORACLE_GRIDS`),
    ``settings`` (:class:`~clarity_gym.oracle.SolverSettings`; ``dt=None`` or no settings: dt
    ``clarity_gym.oracle.tasks.oracle_dt(config, grid, settings.turn_steps)``), ``controls_per_axis``, ``cache``,
    ``cache_dir``, ``progress``, ``lookahead`` (steps of the lookahead, >= 1), ``beam`` (0: no plan).
    """

    def __init__(
        self,
        observation_space,
        action_space,
        config=None,
        *,
        value_function: ValueFunction | None = None,
        state_shape=None,
        q_points: int | None = None,
        settings: SolverSettings | None = None,
        controls_per_axis: int = 3,
        cache: bool = True,
        cache_dir=None,
        progress: bool | None = None,
        lookahead: int = 2,
        beam: int = 0,
    ):
        super().__init__(observation_space, action_space, config)
        self.lookahead = check_depth(lookahead)
        if isinstance(beam, bool) or not isinstance(beam, (int, np.integer)) or beam < 0:
            raise ValueError(f"beam must be an integer >= 0 (0: act by lookahead), got {beam!r}")
        self.beam = int(beam)
        if not isinstance(config, PerceiveConfig):
            raise wrong_env("hjb", "a ClarityPerceive env (a PerceiveConfig)", config)
        if value_function is None:
            value_function = solve_task(config, state_shape, q_points, settings, controls_per_axis, cache=cache,
                                        cache_dir=cache_dir, progress=progress)
        elif abs(value_function.horizon - config.horizon) > 1e-9:
            raise ValueError(f"value_function horizon {value_function.horizon} != env horizon {config.horizon}")
        self.value_function = value_function
        self._u_high = np.asarray(config.make_dynamics().u_high, dtype=np.float64)

    def initial_state(self, batch_size: int):
        if not self.beam:
            return None
        n, m, N = self.observation_space["state"].shape[0], len(self._u_high), self.config.n_steps
        return {"controls": np.zeros((batch_size, N, m)), "states": np.full((batch_size, N + 1, n), np.nan)}

    def act(self, observation, state, deterministic: bool = True):
        x = np.asarray(observation["state"], dtype=np.float64)
        q = np.asarray(observation["clarity"], dtype=np.float64).reshape(len(x))
        t = self.config.horizon - np.asarray(observation["time_to_go"], dtype=np.float64).reshape(len(x))
        if self.beam:
            return self._replay(t, x, q, state)
        u = self.value_function.optimal_control(t, x, q, depth=self.lookahead)
        return np.clip(u / self._u_high, -1.0, 1.0), state

    def _replay(self, t, x, q, state):
        """The planned control of each row at its step, planning anew where the state left the plan."""
        dt, N = self.config.dt, self.config.n_steps
        angles = self.value_function.problem.dynamics.angle_dims
        out = np.zeros((len(x), len(self._u_high)))
        for b in range(len(x)):
            k = min(round(t[b] / dt), N - 1)
            d = x[b] - state["states"][b, k]
            for a in angles:  # headings compare on the circle
                d[a] = wrap_angle(d[a])
            if not np.all(np.abs(d) <= 1e-4):  # fresh episode (NaN) or off the plan: plan from here
                plan = self.value_function.plan(t[b], x[b], q[b], step=dt, beam=self.beam,
                                                rate_samples=self.config.rate_samples)
                state["controls"][b, k:k + len(plan.controls)] = plan.controls
                state["states"][b, k:k + len(plan.states)] = plan.states
            out[b] = state["controls"][b, k]
        return np.clip(out / self._u_high, -1.0, 1.0), state


def make_hjb(env, arg: str | None = None, **kwargs) -> HJBPolicy:
    """``"hjb"`` or ``"hjb:beam=1000,lookahead=2"`` (spec options override keyword arguments' defaults)."""
    opts = parse_options(arg, {"lookahead": kwargs.pop("lookahead", 2), "beam": kwargs.pop("beam", 0)}, "hjb policy")
    policy = HJBPolicy.from_env(env, **opts, **kwargs)
    policy.name = "hjb"
    return policy
