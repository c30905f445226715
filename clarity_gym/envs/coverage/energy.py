"""The energy filter of persistent monitoring (docs/persistent.md): keep a return to a charging station
possible, whatever the nominal action.

The return inequality. With ``d(x)`` the distance to the nearest station, ``v`` the robot's
``max_speed`` and ``P_v = p_idle + p_move v^2`` the draw at full speed,

    s >= sigma(x) = (d(x) / v) P_v / E_cap + p_idle dt / E_cap + margin.

The first term is what a straight return at full speed costs; the second the idle drain of its last,
partial step (the discretisation margin); ``margin >= 0`` is the stated margin (default the config's
``return_margin``).

The filter (:class:`EnergyFilter`). Each step it predicts, with the model's own move and battery step,
the state ``(x', s')`` the nominal action leads to; if ``s' >= sigma(x')`` it keeps the nominal action,
otherwise it switches to the fallback: fly to the nearest station at full speed (the last step lands on
it), then hover there until the charge reaches ``full``, then hand back to the nominal.

Why it never depletes, from any start with ``s >= sigma(x)``: a kept nominal action satisfies the
inequality at the next step by the check. A fallback step from ``d >= v dt`` moves ``v dt`` straight
toward the station (inside the convex domain, so never clipped): ``d`` drops by ``v dt``, ``sigma`` by
``P_v dt / E_cap``, exactly what the step drains (charging only adds), so ``s - sigma`` does not
decrease. The last step (``d < v dt``, speed ``d / dt``) costs ``(p_idle dt + p_move d^2 / dt) / E_cap
<= (d / v) P_v / E_cap + p_idle dt / E_cap``, so the robot lands with ``s >= margin >= 0``, at the
station, where an empty battery is no depletion and the charge grows (``charge_rate > p_idle / E_cap``).
Hence ``s > 0`` at every step away from a station.
"""

from __future__ import annotations

import numpy as np

__all__ = ["EnergyFilter"]


class EnergyFilter:
    """The return filter for a coverage model with a battery (numpy), on batches ``(B, N, ...)``.

    ``margin``: the stated margin (state of charge, ``>= 0``; default the config's ``return_margin``).
    ``full``: the charge at which a robot at a station hands back to the nominal (default 1).
    ``slack``: added to the check's margin where the state is read from float32 observations.
    """

    def __init__(self, model, margin: float | None = None, full: float = 1.0, slack: float = 0.0):
        if getattr(model, "battery", None) is None:
            raise ValueError("the energy filter needs a coverage model with a battery (ClarityPersistent-v0)")
        from ...config import check_number

        cfg = model.config
        self.model, self.config, self.battery = model, cfg, model.battery
        self.margin = cfg.return_margin if margin is None else check_number("margin", margin, low=0, high=1, high_open=True)
        self.full = check_number("full", full, low=0, low_open=True, high=1)
        self.slack = check_number("slack", slack, low=0, high=1)
        self.N, self.m = model.n_robots, model.control_dim
        self.speed = np.array(cfg.robot_values("max_speed"), np.float64)  # (N,)

    def required(self, x) -> np.ndarray:
        """``sigma(x)`` ``(B, N)``: the charge the filter keeps at positions ``x (B, N, n)``."""
        _, d = self.battery.nearest(x)
        return self.config.required_soc(d, self.margin, self.speed)

    def keeps(self, x, soc, action) -> np.ndarray:
        """``(B, N)`` bools: the normalised ``action (B, N, m)`` leads to ``s' >= sigma(x')`` (the model's move
        and battery step, exactly)."""
        x = np.asarray(x, np.float64)
        action = np.asarray(action, np.float64).reshape(len(x), self.N, self.m)
        x_next = self.model.robots.move(x.copy(), action, self.config.dt)
        s_next, _ = self.battery.next_soc(np.asarray(soc, np.float64), x, self.model.control(action))
        return s_next >= self.required(x_next) + self.slack

    def fallback(self, x) -> np.ndarray:
        """Normalised actions ``(B, N, m)`` flying straight to the nearest station at ``max_speed``; the step
        that would pass it lands on it (speed ``d / dt``); zero on it."""
        offset, d = self.battery.nearest(np.asarray(x, np.float64))
        step = np.minimum(self.speed * self.config.dt, d)  # distance covered this step
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(d[..., None] > 0, offset * (step / (d * self.config.dt))[..., None], 0.0)
        return u / self.speed[:, None]

    def filter(self, x, soc, action, returning):
        """One step of the filter: ``(action', returning', intervened)`` for states ``x (B, N, n)``, charges
        ``soc (B, N)``, nominal normalised actions ``(B, N, m)`` and the mode ``returning (B, N)`` (flying
        home or charging). A returning robot hands back once ``soc >= full`` (and ``soc >= sigma(x)``); a robot whose nominal action
        breaks the inequality at the next step starts returning; ``intervened``: the fallback replaced the
        nominal action."""
        x = np.asarray(x, np.float64)
        soc = np.asarray(soc, np.float64)
        a = np.asarray(action, np.float64).reshape(len(x), self.N, self.m)
        back = np.asarray(returning, bool) & ~((soc >= self.full) & (soc >= self.required(x)))
        back = back | ~self.keeps(x, soc, a)  # where already returning the check is moot
        out = np.where(back[..., None], self.fallback(x), a)
        return out, back, back.copy()
