"""``energy-return:nominal=SPEC``: any policy behind the energy filter of persistent monitoring
(``ClarityPersistent-v0``, and ``ClarityPersistentTeam-v0`` with the queue reserve and pad rule;
:class:`clarity_gym.envs.coverage.energy.EnergyFilter`, docs/persistent.md).

Each step the nominal policy acts on the observation; the filter keeps its action while the return
inequality ``s' >= sigma(x')`` holds at the next step, else flies to the nearest station at full speed
and charges there until full, then hands back. Position and charge come from the observation (``state``
of the ``dict`` form or ``position`` of the ``ego`` form, and ``soc``), float32, so the check adds a
slack of ``1e-6``.
"""

from __future__ import annotations

import numpy as np

from clarity_gym.envs.coverage.energy import EnergyFilter

from .base import Policy, act_nominal, initial_nominal_state, reset_nominal, split_nominal, wrong_env
from .options import option_number, parse_options

__all__ = ["EnergyReturnPolicy", "make_energy_return"]

#: The check's slack for float32 observations of the position and the charge.
OBS_SLACK = 1e-6
_OPTIONS = {"margin": None, "full": 1.0}


class EnergyReturnPolicy(Policy):
    """A nominal policy filtered by :class:`~clarity_gym.envs.coverage.energy.EnergyFilter`.

    ``last_info`` holds the last call's per-row ``intervened`` and ``returning``; ``episode_counts``
    the ``interventions`` (robot steps where the fallback replaced the nominal action) since :meth:`reset`.
    The recurrent state is the filter's mode ``returning (B, N)`` and the nominal's own (keys
    ``nominal.<key>``).
    """

    name = "energy-return"

    def __init__(self, observation_space, action_space, config=None, *, nominal: Policy, margin=None, full=1.0):
        super().__init__(observation_space, action_space, config)
        from clarity_gym.envs.coverage.battery import has_battery
        from clarity_gym.envs.coverage.model import CoverageModel

        if not has_battery(config):
            raise wrong_env(self.name, "an env with a battery (ClarityPersistent-v0)", config)
        keys = set(getattr(observation_space, "spaces", {}))
        if "soc" not in keys or not ({"state"} <= keys or {"position"} <= keys):
            raise ValueError(f"{self.name} needs the dict or ego observation (with 'soc' and 'state' or 'position'), "
                             f"got {sorted(keys) if keys else type(observation_space).__name__}")
        if not callable(getattr(nominal, "predict", None)):
            raise ValueError(f"{self.name}: nominal must be a policy with predict() or a policy spec, got {nominal!r}")
        self.nominal = nominal
        self.model = CoverageModel(config)
        self.filter = EnergyFilter(self.model, margin=margin, full=full, slack=OBS_SLACK)
        self.last_info: dict = {}
        self.episode_counts = {"interventions": 0}

    def reset(self) -> None:
        super().reset()
        self.episode_counts = {"interventions": 0}
        reset_nominal(self.nominal)

    def initial_state(self, batch_size: int):
        return {"returning": np.zeros((batch_size, self.filter.N), bool), **initial_nominal_state(self.nominal, batch_size)}

    def positions(self, observation) -> np.ndarray:
        """The robots' states ``(B, N, n)`` from a batched observation."""
        N, n = self.filter.N, self.model.state_dim
        if "state" in observation:
            return np.asarray(observation["state"], np.float64).reshape(-1, N, n)
        lo, hi = self.model.grid.low, self.model.grid.high
        pos = np.asarray(observation["position"], np.float64).reshape(-1, N, 2)
        return lo + (pos + 1.0) * 0.5 * (hi - lo)

    def act(self, observation, state, deterministic: bool = True):
        B = len(np.asarray(observation["soc"]))
        a_nom, nom = act_nominal(self.nominal, observation, state, deterministic)
        x = self.positions(observation)
        soc = np.asarray(observation["soc"], np.float64).reshape(B, self.filter.N)
        a_nom = np.asarray(a_nom, np.float64).reshape(B, self.filter.N, self.model.control_dim)
        action, returning, hit = self.filter.filter(x, soc, a_nom, state["returning"])
        self.episode_counts["interventions"] += int(hit.sum())
        self.last_info = {"intervened": hit.any(1), "returning": returning.any(1)}
        return action.reshape(B, *self.action_space.shape), {"returning": returning, **nom}


def default_nominal(env) -> str:
    """The default nominal spec: ``team-ergodic-clarity`` on a team env (``ClarityPersistentTeam-v0``), else
    ``ergodic-clarity``."""
    config = getattr(getattr(env, "unwrapped", env), "config", None)
    return "team-ergodic-clarity" if getattr(config, "n_robots", 1) > 1 else "ergodic-clarity"


def make_energy_return(env, arg=None, **kwargs) -> EnergyReturnPolicy:
    """Registry factory: ``"energy-return:nominal=ergodic-clarity"``, ``"energy-return:margin=0.05,full=0.9,
    nominal=greedy"`` (everything after ``nominal=`` is the nominal's spec; default nominal
    ``ergodic-clarity``, ``team-ergodic-clarity`` on a team env); in Python ``nominal=`` may also be a policy
    object. On a team the filter adds the queue reserve and the pad rule (first come at the station)."""
    arg, nominal = split_nominal(arg, kwargs, env, default=default_nominal(env))
    opts = {**parse_options(arg, _OPTIONS, "energy-return"), **kwargs}
    if opts["margin"] is not None:
        option_number("energy-return", "margin", opts["margin"], low=0, high=1, high_open=True)
    option_number("energy-return", "full", opts["full"], low=0, low_open=True, high=1)
    return EnergyReturnPolicy.from_env(env, nominal=nominal, **opts)
