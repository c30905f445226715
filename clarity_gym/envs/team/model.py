"""The team coverage task's model: the coverage model itself (:class:`~clarity_gym.envs.coverage.model.CoverageModel`)
for a :class:`~clarity_gym.envs.team.config.TeamConfig`, whose robot axis holds ``n_robots`` robots. Fusion,
map sharing, per-robot parameters, separation and collisions are its parts
(:mod:`clarity_gym.envs.coverage.robots`), as the field is (:mod:`clarity_gym.envs.coverage.field`).

Decay. ``Q`` is a number, an ``(nx, ny)`` map or ``"hotspots"`` (a map drawn per episode at reset, after
the target, kept in ``state.Q``); every map of a team (each robot's, with ``"range"``) decays by the team's
``Q(p)`` in eq. clarity_dynamics.

Field (``field=``, ``sharing="global"`` only). The shared map carries the coverage task's truth ``m`` and
per-cell Kalman estimate ``mu``. Independent measurements with information rates ``gamma_i`` are, for the
estimate, one measurement of rate ``sum_i gamma_i``; so every cell of the robots' sensing windows takes
one measurement per step with the fused rate ``gamma(p)`` (eq. clarity_dynamics), its information ``g``
from the exact split of the step (:func:`~clarity_gym.field.kalman.split_parameters`), and the filter's
variance stays ``1/q - 1``. The noise is drawn from the team's generator, one normal per window cell in
cell order (a cell of no robot's footprint keeps its mean): one robot draws exactly what
``ClarityCoverage-v0`` draws.
"""

from __future__ import annotations

from ..coverage.model import CoverageModel, CoverageState
from ..coverage.robots import robot_names

__all__ = ["TeamModel", "TeamState", "robot_names"]

#: The team task's model and state: the coverage model's, with a robot axis of ``n_robots``.
TeamModel = CoverageModel
TeamState = CoverageState
