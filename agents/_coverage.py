"""What a coverage baseline may know about its env besides the observation: the grid, the time step, the
robot's speed limits, the sensor's peak information rate and the decay ``Q`` of every cell; plus the
velocity -> action map."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from clarity_gym.clarity import information_rate
from clarity_gym.dynamics import wrap_angle
from clarity_gym.grid import Grid

__all__ = ["CoverageSetup", "require_coverage_dict"]

#: Keys of the coverage env's dict observation (``obs_type="dict"``), which the baselines read.
COVERAGE_KEYS = ("state", "clarity", "target")


def require_coverage_dict(observation_space, where: str) -> None:
    """``ValueError`` naming ``where`` unless ``observation_space`` is the coverage env's dict observation."""
    from gymnasium import spaces

    keys = sorted(observation_space.spaces) if isinstance(observation_space, spaces.Dict) else None
    if keys is None or not set(COVERAGE_KEYS) <= set(keys):
        got = f"a Dict of {keys}" if keys is not None else type(observation_space).__name__
        raise ValueError(f"{where} needs the coverage env's dict observation ({', '.join(COVERAGE_KEYS)}; "
                         f"obs_type='dict'), got {got}")


@dataclass(frozen=True)
class CoverageSetup:
    """The env facts a coverage baseline uses, read from a coverage env config (``CoverageConfig``)."""

    grid: Grid
    dt: float
    dynamics: str = "single_integrator"
    max_speed: float = 1.0
    max_turn_rate: float = 1.0
    gamma: float = 1.0  #: peak information rate C^2/R of the sensor (a cell right under the robot)
    #: Decay of eq. clarity_dynamics: a number, a read-only ``(nx, ny)`` map, or the name of the config's
    #: generator (``"hotspots"``), which draws a map per episode that only the observation's ``"decay"`` shows.
    Q: Any = 0.0

    @classmethod
    def from_config(cls, config, where: str = "policy") -> "CoverageSetup":
        from .base import wrong_env

        needs = "a one-robot coverage env (ClarityCoverage-v0, ClarityCoverageDecay-v0, ClarityFieldDecay-v0)"
        if config is None or not hasattr(config, "grid_shape"):
            raise wrong_env(where, needs, config)
        if hasattr(config, "robot_config"):
            raise wrong_env(where, needs, config, " (a team env: use a team-* policy)")
        grid = getattr(config, "grid", None) or Grid(config.grid_shape, config.bounds)
        if hasattr(config, "make_sensor"):
            centre = grid.low[None] * 0.5 + grid.high[None] * 0.5
            x = np.zeros((1, 3 if getattr(config, "dynamics", "") == "dubins" else 2))
            x[:, :2] = centre
            gamma = float(np.asarray(config.make_sensor().information_rate(x, centre)).reshape(-1)[0])
        else:
            gamma = float(information_rate(config.C, config.R))
        return cls(
            grid=grid,
            dt=float(config.dt),
            dynamics=str(getattr(config, "dynamics", "single_integrator")),
            max_speed=float(config.max_speed),
            max_turn_rate=float(getattr(config, "max_turn_rate", 1.0)),
            gamma=gamma,
            Q=_decay(getattr(config, "Q", 0.0), grid),
        )

    @property
    def decay_per_episode(self) -> bool:
        """Whether ``Q`` is drawn per episode (a generator name), so that it must be read from the observation."""
        return isinstance(self.Q, str)

    def require_decay(self, observation_space, where: str = "policy") -> None:
        """``ValueError`` naming ``where`` if ``Q`` is drawn per episode and ``observation_space`` lacks ``"decay"``."""
        spaces = getattr(observation_space, "spaces", None) or {}
        if self.decay_per_episode and "decay" not in spaces:
            raise ValueError(f"{where} needs the decay map: config key Q={self.Q!r} draws one per episode, which only "
                             f"the observation shows; make the env with obs_keys=('decay',)")

    def decay(self, observation) -> float | np.ndarray:
        """The decay ``Q(p)`` of every cell for a batch of observations.

        ``observation["decay"]`` as float64 ``(B, nx * ny)`` when ``Q`` is drawn per episode; otherwise the
        config's own value, exact (the observation's float32 copy of a fixed ``Q`` is that value rounded): the
        number, or the map flattened to ``(1, nx * ny)`` (C order, as the observation's maps).
        """
        if isinstance(self.Q, np.ndarray):
            return self.Q.reshape(1, -1)
        if not self.decay_per_episode:
            return self.Q
        if "decay" not in observation:
            raise ValueError(f"Q={self.Q!r} draws a decay map per episode: the observation needs 'decay' "
                             f"(make the env with obs_keys=('decay',))")
        d = np.asarray(observation["decay"], dtype=np.float64)
        return d.reshape(len(np.asarray(observation["state"])), -1)

    def velocity_to_action(self, v: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Desired planar velocities ``(B, 2)`` (m/s) -> normalised env actions.

        Single integrator: ``a = v / max_speed``. Dubins boat (constant speed): turn toward the heading of
        ``v`` as fast as needed to reach it in one step, within ``max_turn_rate``; a zero ``v`` keeps going
        straight.
        """
        if self.dynamics == "dubins":
            want = np.arctan2(v[:, 1], v[:, 0])
            err = wrap_angle(want - state[:, 2])
            err = np.where(np.hypot(v[:, 0], v[:, 1]) > 0, err, 0.0)
            return np.clip(err / (self.dt * self.max_turn_rate), -1.0, 1.0)[:, None]
        return v / self.max_speed


def _decay(Q, grid: Grid):
    """A config's ``Q`` as :class:`CoverageSetup` keeps it: float, read-only ``grid.shape`` float64 map, or name."""
    if isinstance(Q, str):
        return Q
    if np.ndim(Q) == 0:
        return float(Q)
    Q = np.array(Q, dtype=np.float64)
    if Q.shape != tuple(grid.shape):
        raise ValueError(f"decay map Q must have shape grid_shape {tuple(grid.shape)}, got {Q.shape}")
    Q.setflags(write=False)
    return Q
