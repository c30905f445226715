"""A simple heuristic for the perceivability task (``ClarityPerceive*``; paper Sec. IV-C): fly to the
sensing square and stay, the baseline that the HJB oracle's value (``agents.hjb``) and RL are measured
against.

The square's current (``w_x = 3 x2``, 3 to 9 m/s) is stronger than the robot (2 m/s), so "stay" means:
inside the square, push upstream at full speed along its lower edge, where the current is weakest; once
swept out downstream, drop below the current (``x2 <= 0``, where ``w_x = 0``), go back upstream, and
climb into the square at its upstream lower corner.
"""

from __future__ import annotations

import math

import numpy as np

from clarity_gym.dynamics import wrap_angle
from clarity_gym.envs.perceive import PerceiveConfig

from .base import Policy, wrong_env
from .options import option_number, parse_options

__all__ = ["FlyAndStay", "make_fly_and_stay"]


class FlyAndStay(Policy):
    """Fly to the sensing square's upstream lower corner and stay along its lower edge (stateless).

    Waypoints: inside the square, ``p* = (x_lo + inset, y_lo + inset)``'s height is held while pushing
    upstream at full speed; swept out (downstream of the square, or above it) and above ``lane`` (m), the
    robot heads straight down to ``lane - 0.5``; below ``lane`` and downstream of ``p*``, upstream to
    ``(x_lo + inset, lane - 0.5)``; above ``lane`` under the square, straight up into it; elsewhere to
    ``p*``. The single integrator commands ``u = clip(gain (p - x) - w(x))`` (the current cancelled where
    it can be); the Dubins boat turns (``gain`` times the heading error, clipped) towards the water
    velocity that would move it at full speed towards the waypoint.
    """

    def __init__(self, observation_space, action_space, config=None, *, inset: float = 0.05, lane: float = 0.3,
                 gain: float = 5.0):
        super().__init__(observation_space, action_space, config)
        if not isinstance(config, PerceiveConfig):
            raise wrong_env("fly-and-stay", "a ClarityPerceive env (a PerceiveConfig)", config)
        where = "fly-and-stay"
        self.inset = option_number(where, "inset", inset, low=0)
        self.lane = option_number(where, "lane", lane)
        self.gain = option_number(where, "gain", gain, low=0, low_open=True)
        self.dynamics = config.make_dynamics()
        self._lo, self._hi = np.array(config.region_low), np.array(config.region_high)
        self._u_high = np.asarray(self.dynamics.u_high, np.float64)

    def waypoints(self, p):
        """Per row of positions ``p (B, 2)``: the waypoint and whether the row is inside the square."""
        corner = self._lo + self.inset
        inside = np.all((p >= self._lo) & (p <= self._hi), axis=1)
        below = p[:, 1] <= self.lane
        swept = (p[:, 0] > self._hi[0]) | ((p[:, 0] > corner[0]) & (p[:, 1] > self._hi[1]))
        descend = ~inside & ~below & swept
        upstream = ~inside & below & (p[:, 0] > corner[0] + 0.5)
        climb = ~inside & ~below & ~swept & (p[:, 0] >= self._lo[0])
        wp = np.tile(corner, (len(p), 1))
        wp[descend] = np.stack([p[descend, 0], np.full(int(descend.sum()), self.lane - 0.5)], 1)
        wp[upstream] = (corner[0], self.lane - 0.5)
        wp[climb] = np.stack([p[climb, 0], np.full(int(climb.sum()), corner[1])], 1)
        return wp, inside

    def act(self, observation, state, deterministic: bool = True):
        x = np.asarray(observation["state"], np.float64)
        p = x[:, :2]
        w = np.asarray(self.dynamics.flow(p), np.float64)
        wp, inside = self.waypoints(p)
        v_max = float(self.config.max_speed)
        # desired velocity over the ground: towards the waypoint; inside, straight upstream at the edge's height
        d = self.gain * (wp - p)
        d[inside, 0] = -math.inf
        if self.config.dynamics != "dubins":
            u = np.clip(np.where(np.isinf(d), d, d - w), -self._u_high, self._u_high)
            return u / self._u_high, state
        # Dubins: point the water velocity so that water + current runs towards the waypoint
        norm = np.linalg.norm(np.where(np.isinf(d), 0.0, d), axis=1, keepdims=True)
        g = np.where(np.isinf(d), np.array([-1.0, 0.0]), d / np.maximum(norm, 1e-9))
        g[inside, 1] = np.clip(d[inside, 1], -1.0, 1.0)
        water = v_max * g - np.where(inside[:, None], 0.0, w)
        heading = np.arctan2(water[:, 1], water[:, 0])
        turn = np.clip(self.gain * wrap_angle(heading - x[:, 2]), -self._u_high[0], self._u_high[0])
        return (turn / self._u_high[0])[:, None], state


def make_fly_and_stay(env, arg: str | None = None, **kwargs) -> FlyAndStay:
    """``"fly-and-stay"`` or ``"fly-and-stay:inset=0.05,lane=0.3,gain=5"`` (the defaults, tuned on 40 validation starts)."""
    opts = parse_options(arg, {"inset": kwargs.pop("inset", 0.05), "lane": kwargs.pop("lane", 0.3),
                               "gain": kwargs.pop("gain", 5.0)}, "fly-and-stay")
    policy = FlyAndStay.from_env(env, **opts, **kwargs)
    policy.name = "fly-and-stay"
    return policy
