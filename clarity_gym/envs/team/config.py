"""The team coverage task's configuration (docs/teams.md): the coverage task's keys, some of them per
robot, plus the team's own (robot count, map sharing, separation)."""

from __future__ import annotations

import numbers
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ...config import MAX_SCALE, SCALE, check_bool, check_choice, check_number, check_pair
from ..coverage.config import RESET_KEYS, SPACE_KEYS, CoverageConfig, check_grid

__all__ = ["MAX_ROBOTS", "PER_ROBOT_KEYS", "RESET_KEYS", "SHARING", "SPACE_KEYS", "TeamConfig"]

#: The largest team (``n_robots``).
MAX_ROBOTS = 1024

#: Keys that may be one value for the whole team or a sequence of ``n_robots`` values.
PER_ROBOT_KEYS = ("max_speed", "footprint_radius", "R")
#: Map sharing rules (see :class:`TeamConfig`).
SHARING = ("global", "range")
#: The coverage task's space keys plus the team's: the robot count and the sharing rule fix the spaces.
SPACE_KEYS = SPACE_KEYS | {"n_robots", "sharing"}


@dataclass(frozen=True)
class TeamConfig(CoverageConfig):
    """Every parameter of the team task: :class:`~clarity_gym.envs.coverage.CoverageConfig`'s keys with the
    same meaning and defaults (the Fig. 2 map), and:

    - ``n_robots``: team size (default 4).
    - ``max_speed``, ``footprint_radius``, ``R``: one value, or a sequence of ``n_robots`` values for a
      heterogeneous team (robot ``i`` gets item ``i``).
    - ``start``: ``"spread"`` (default: along ``y = 0.2`` from ``x = 0.2`` to ``0.8``, fractions of the
      bounds; one robot starts at (0.2, 0.2), the coverage task's start), ``"random"`` (each robot uniform
      over the domain) or ``n_robots`` ``(x1, x2)`` pairs.
    - ``sharing``: ``"global"`` (one fused map) or ``"range"`` (each robot its own map, merged with the
      robots within ``comm_radius``; see :mod:`clarity_gym.envs.team.model`).
    - ``comm_radius``: metres, ``>= 0`` (``inf``: always connected); read with ``sharing="range"`` only.
    - ``min_separation``: ``None`` (no check) or metres: robots closer than this collide; collisions count
      in ``info`` and, with ``terminate_on_collision``, end the episode.
    - ``Q``, ``field``, ``obs_keys``, ``split``: as in the coverage task, for the team's map(s). A ``field``
      needs ``sharing="global"`` (one shared estimate); ``correlation`` is not supported for teams (the
      team's filter keeps independent cells).

    A per-robot key keeps the form it was given (``robot_values(key)`` gives the ``n_robots`` values;
    ``robot_starts`` the start positions). Every robot's own view (:meth:`robot_config`) is a valid
    ``CoverageConfig``: the shared keys are validated by the coverage task's own checks, each failure
    naming its key.
    """

    ROBOT_INFO = True

    n_robots: int = 4
    max_speed: Any = 0.5
    footprint_radius: Any = 0.1
    R: Any = 0.5
    start: Any = "spread"
    sharing: str = "global"
    comm_radius: float = 0.3
    min_separation: float | None = None
    terminate_on_collision: bool = True

    def __post_init__(self):
        n = self.n_robots
        if not isinstance(n, numbers.Integral):
            n = None  # a float or a string is not a team size, even 4.0
        object.__setattr__(self, "n_robots", n := int(check_number("n_robots", n, low=1, high=MAX_ROBOTS, integer=True)))
        values = {key: _per_robot(key, getattr(self, key), n) for key in PER_ROBOT_KEYS}
        object.__setattr__(self, "_values", values)
        for key in PER_ROBOT_KEYS:  # a number stays a number (so n_robots may change); a list becomes a tuple
            value = getattr(self, key)
            object.__setattr__(self, key, values[key][0] if _is_number(value) else values[key])
        check_choice("sharing", self.sharing, set(SHARING))
        if self.correlation is not None:
            raise ValueError(
                f"config key 'correlation' must be None for a team (its filter keeps independent cells), got {self.correlation!r}"
            )
        if self.field is not None and self.sharing != "global":
            raise ValueError(
                f"config key 'field' {self.field!r} needs sharing='global' (one shared estimate), got sharing={self.sharing!r}"
            )
        object.__setattr__(self, "comm_radius", check_number("comm_radius", self.comm_radius, low=0, high=MAX_SCALE, allow_inf=True))
        if self.min_separation is not None:
            object.__setattr__(self, "min_separation", check_number("min_separation", self.min_separation, **SCALE))
        object.__setattr__(self, "terminate_on_collision", check_bool("terminate_on_collision", self.terminate_on_collision))
        # The shared keys through the coverage task's checks, once per distinct robot (start aside); the team
        # keeps the first view's normalised values, so it reads them exactly as a single robot's env does.
        keys = [self._robot_key(i) for i in range(n)]
        views: dict = {}
        for i, key in enumerate(keys):
            if key not in views:
                views[key] = self._make_view(i)
        object.__setattr__(self, "_views", views)
        first = next(iter(views.values()))
        for f in _SHARED:
            object.__setattr__(self, f, getattr(first, f))
        check_grid(first.grid, n if self.sharing == "range" else 1)
        starts = self._starts()
        if not isinstance(self.start, str):
            object.__setattr__(self, "start", starts)
        object.__setattr__(self, "_start_positions", starts)
        robots = tuple(
            views[keys[i]] if starts == "random" else replace(views[keys[i]], start=starts[i]) for i in range(n)
        )
        object.__setattr__(self, "_robots", robots)

    def _starts(self):
        """``start`` as ``"random"`` or a tuple of ``n_robots`` pairs inside the bounds."""
        n, start = self.n_robots, self.start
        (x_lo, x_hi), (y_lo, y_hi) = self.bounds
        if isinstance(start, str):
            check_choice("start", start, {"spread", "random"})
            if start == "random":
                return start
            fx = [0.2] if n == 1 else [0.2 + 0.6 * i / (n - 1) for i in range(n)]
            return tuple((x_lo + f * (x_hi - x_lo), y_lo + 0.2 * (y_hi - y_lo)) for f in fx)
        out = []
        for p in _one_per_robot("start", start, n, f"'spread', 'random' or {n} (x1, x2) pairs"):
            s = check_pair("start", p)
            if not (x_lo <= s[0] <= x_hi and y_lo <= s[1] <= y_hi):
                raise ValueError(f"config key 'start' must lie inside bounds {self.bounds}, got {p!r}")
            out.append(s)
        return tuple(out)

    def robot_values(self, key: str) -> tuple:
        """The ``n_robots`` values of a per-robot key (``max_speed``, ``footprint_radius``, ``R``)."""
        if key not in PER_ROBOT_KEYS:
            raise ValueError(f"per-robot keys are {list(PER_ROBOT_KEYS)}, got {key!r}")
        return self._values[key]

    @property
    def robot_starts(self):
        """``"random"`` or the ``n_robots`` start positions (``"spread"`` worked out)."""
        return self._start_positions

    def _robot_key(self, i: int) -> tuple:
        return tuple(self._values[k][i] for k in PER_ROBOT_KEYS)

    def _make_view(self, i: int) -> CoverageConfig:
        """Robot ``i``'s ``CoverageConfig`` with a random start (the start is set per robot)."""
        own = {k: self._values[k][i] for k in PER_ROBOT_KEYS}
        shared = {f: getattr(self, f) for f in _SHARED}
        try:
            return CoverageConfig(**shared, **own, start="random")
        except ValueError as e:
            per_robot = any(repr(k) in str(e) for k in PER_ROBOT_KEYS)
            raise ValueError(f"{e} (robot {i})" if per_robot and self.n_robots > 1 else str(e)) from None

    def robot_config(self, i: int) -> CoverageConfig:
        """Robot ``i``'s own view of the task: a ``CoverageConfig`` with its speed, footprint, noise and start."""
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < self.n_robots:
            raise ValueError(f"robot index must be an integer in [0, {self.n_robots}), got {i!r}")
        return self._robots[i]

    def robot_groups(self) -> list[tuple[CoverageConfig, tuple[int, ...]]]:
        """``[(config, robots), ...]``: robots with equal speed, footprint and noise, in index order
        (a homogeneous team is one group); ``config`` is the first robot's view."""
        groups: dict = {}
        for i in range(self.n_robots):
            groups.setdefault(self._robot_key(i), []).append(i)
        return [(self.robot_config(rows[0]), tuple(rows)) for rows in groups.values()]

    def make_dynamics(self):
        raise ValueError("a team has one dynamics model per robot: use robot_config(i).make_dynamics()")

    def make_sensor(self):
        raise ValueError("a team has one sensor per robot: use robot_config(i).make_sensor()")


def _one_per_robot(key: str, value, n: int, what: str) -> tuple:
    """``value`` as a tuple of ``n`` items; ``ValueError`` naming ``key`` for a string, a non-sequence or
    another length."""
    try:
        items = None if isinstance(value, str) else tuple(value)
    except TypeError:
        items = None
    if items is None:
        raise ValueError(f"config key {key!r} must be {what}, got {value!r}")
    if len(items) != n:
        raise ValueError(f"config key {key!r} must have one value per robot (n_robots = {n}), got {len(items)}: {value!r}")
    return items


def _is_number(value) -> bool:
    """A real scalar (Python or numpy, not a bool): one value for the whole team."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _per_robot(key: str, value, n: int) -> tuple:
    """``value`` (a number or ``n`` numbers) as a tuple of ``n`` plain numbers, each a finite real number
    (:func:`~clarity_gym.config.check_number`; its range is checked by the coverage config)."""
    if _is_number(value):
        return (check_number(key, value),) * n
    items = _one_per_robot(key, value, n, f"a number or {n} numbers (one per robot)")
    try:
        return tuple(check_number(key, v.item() if isinstance(v, np.ndarray) and v.ndim == 0 else v) for v in items)
    except ValueError:
        raise ValueError(f"config key {key!r} must hold finite numbers, got {value!r}") from None


#: The coverage keys every robot of a team shares (all but the per-robot keys and the start).
_SHARED = tuple(f for f in CoverageConfig.__dataclass_fields__ if f not in PER_ROBOT_KEYS and f != "start")
