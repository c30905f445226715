"""Observation types of the coverage task, by name in :data:`OBS_TYPES` (config key ``obs_type``).

Each type has ``space(model)`` and ``observe(model, state)`` returning batched arrays (numpy or torch,
the model's backend).

``"dict"`` (:class:`DictObservation`): the robot state and both maps, flat. ``"ego"``
(:class:`EgoObservation`), for learning: the full ``dict`` observation (two ``nx * ny`` maps) is what the
model-based baselines need, but an MLP learns poorly from it, since the cells that matter move with the
robot. The ego observation gives, all float32 and all functions of the robot state and the two maps (so
a policy trained on it can also be driven from the ``dict`` observation, see :func:`ego_from_dict`):

| key              | space                              | meaning                                          |
|------------------|------------------------------------|--------------------------------------------------|
| `position`       | `Box(-1, 1, (2,))` (Dubins: `(4,)`) | robot position scaled to [-1, 1] (+ cos, sin of heading) |
| `local_deficit`  | `Box(0, 1, (w * w,))`              | clarity deficit ``max(q_T - q, 0)`` in a ``w x w`` cell window centred on the robot's cell (axis-aligned; cells outside the domain read 0) |
| `global_deficit` | `Box(0, 1, (px * py,))`            | the deficit map average-pooled to ``px x py`` blocks |
| `global_target`  | `Box(0, 1, (px * py,))`            | the target map ``q_T`` pooled likewise (where clarity will be needed again as it decays) |

With ``obs_keys`` (any type): ``"decay"`` adds the decay map ``Q`` (``dict``: `decay`, flat; ``ego``:
`global_decay`, pooled) and ``"estimate"`` the filter's estimate of the field (`estimate` /
`global_estimate`), both float32 boxes bounded only by float32's range.

With a battery (``ClarityPersistent-v0``, :mod:`~clarity_gym.envs.coverage.battery`), every type ends with
``soc`` (``Box(0, 1, (N,))``, the robots' states of charge) and ``station`` (``(2 N,)``: the offset from
each robot to its nearest station, metres in ``dict``, ``2 offset / (high - low)`` in ``[-2, 2]`` in ``ego``).

``"flat"`` (:class:`clarity_gym.envs.flat.FlatObservation` of the ``dict`` type): the ``dict`` content as
one float32 ``Box``, keys in the order ``state``, ``clarity``, ``target``, then the ``obs_keys`` maps in
their order; ``"ego_flat"``: the ``ego`` content likewise (``position``, ``local_deficit``,
``global_deficit``, ``global_target``, ``global_<obs_key>``..., and in a team ``others``), for learners
that take no ``Dict`` space and want the view an MLP learns from. ``model.flat_layout()`` gives
``[(key, slice)]``.

Arrays are flattened in C order of ``[ix, iy]``. ``w = 2 r + 1`` with ``r = ceil(2 * footprint_radius /
cell width)`` cells; pooling to ``ego_pool`` blocks (default ``(16, 16)``, fewer on a smaller grid), which split
the cells as evenly as ``round(linspace)`` allows. numpy arrays or torch tensors (the model's backend).
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
from gymnasium import spaces

from ..flat import FlatObservation, flat_space, flatten, layout

__all__ = ["EGO_TYPES", "FLAT_TYPES", "OBS_KEYS", "OBS_TYPES", "DictObservation", "EgoObservation", "ego_from_dict",
           "ego_layout", "flat_type", "obs_maps"]

#: The ``obs_type`` values with the ego view's content, and those whose observation is one flat ``Box``.
EGO_TYPES = frozenset({"ego", "ego_flat"})
FLAT_TYPES = frozenset({"flat", "ego_flat"})

#: Extra maps an observation can carry (config key ``obs_keys``): name -> (low, high) of its box.
_BIG = float(np.finfo(np.float32).max)
OBS_KEYS = {"decay": (0.0, _BIG), "estimate": (-_BIG, _BIG)}


def _battery_parts(model, robots: int, scaled: bool) -> dict:
    """With a battery, the boxes of ``soc`` and ``station`` (:meth:`Battery.parts`); else none."""
    battery = getattr(model, "battery", None)
    return {} if battery is None else battery.parts(robots, scaled)


def _extra_maps(model, state) -> dict:
    """The ``obs_keys`` maps of a state, ``(B, nx, ny)`` in the model's backend."""
    out = {}
    for k in model.config.obs_keys:
        if k == "decay":
            Q = model.decay(state)
            out[k] = Q if getattr(Q, "ndim", 0) else (state.q_target * 0.0 + Q)
        else:
            out[k] = state.mu
    return out


def _flat32(model, a, B):
    if model.device is not None:
        return model.xp.as_tensor(a, device=model.device).reshape(B, -1).to(model.xp.float32, copy=True)
    return np.asarray(a, dtype=np.float32).reshape(B, -1)


class DictObservation:
    """``{"state": robot state, "clarity": q map, "target": q_T map}``, float32.

    The maps are flattened to vectors of ``nx * ny`` (C order of ``[ix, iy]``) so that every SB3 policy
    and checker accepts them; :func:`obs_maps` reshapes them back to ``(..., nx, ny)``.
    """

    @staticmethod
    def parts(model) -> dict:
        """The boxes by key, in the flat order."""
        shape = (model.grid.shape[0] * model.grid.shape[1],)
        maps = (model.n_robots * shape[0],) if model.sensing.mode == "range" else shape
        return {
            "state": spaces.Box(model._obs_low, model._obs_high, dtype=np.float32),
            "clarity": spaces.Box(0.0, 1.0, maps, np.float32),
            "target": spaces.Box(0.0, 1.0, shape, np.float32),
            **{k: spaces.Box(*OBS_KEYS[k], shape, np.float32) for k in model.config.obs_keys},
            **_battery_parts(model, model.n_robots, scaled=False),
        }

    @staticmethod
    def space(model) -> spaces.Dict:
        return spaces.Dict(DictObservation.parts(model))

    @staticmethod
    def observe(model, state) -> dict:
        B = len(state.x)
        extra = {k: _flat32(model, v, B) for k, v in _extra_maps(model, state).items()}
        if model.device is not None:
            f32 = model.xp.float32
            out = {
                "state": state.x.reshape(B, -1).to(f32).clamp_(model._obs_low_t, model._obs_high_t),
                "clarity": state.q.reshape(B, -1).to(f32, copy=True),
                "target": state.q_target.reshape(B, -1).to(f32, copy=True),
                **extra,
            }
        else:
            x = state.x.reshape(B, -1).astype(np.float32)
            # float32 rounding of an in-range float64 can step outside the float32 bounds: clip to them.
            np.minimum(np.maximum(x, model._obs_low, out=x), model._obs_high, out=x)
            out = {
                "state": x,
                "clarity": state.q.reshape(B, -1).astype(np.float32),
                "target": state.q_target.reshape(B, -1).astype(np.float32),
                **extra,
            }
        if model.battery is not None:
            out.update(model.battery.observe(state, scaled=False))
        return out


def obs_maps(observation: dict, grid_shape) -> tuple[np.ndarray, np.ndarray]:
    """``(q, q_T)`` maps of shape ``(..., nx, ny)`` from a (possibly batched) dict observation."""
    q = np.asarray(observation["clarity"])
    t = np.asarray(observation["target"])
    return q.reshape(*q.shape[:-1], *grid_shape), t.reshape(*t.shape[:-1], *grid_shape)


#: Blocks per axis of the pooled maps when ``ego_pool`` is None (fewer on a smaller grid).
DEFAULT_POOL = 16
#: Half-width of the local window, in footprint radii.
LOCAL_REACH = 2.0


def ego_layout(config) -> tuple[int, tuple[int, int]]:
    """``(r, (px, py))``: local window half-width in cells and pooled shape for a coverage config."""
    grid = config.grid
    cell = min(grid.cell_size)
    r = max(1, int(math.ceil(LOCAL_REACH * config.footprint_radius / cell - 1e-9)))
    pool = config.ego_pool if config.ego_pool is not None else tuple(min(DEFAULT_POOL, n) for n in grid.shape)
    return r, pool


def _pool_matrix(n: int, p: int) -> np.ndarray:
    """``(p, n)`` averaging matrix: row ``i`` averages the cells of block ``i``."""
    edges = np.round(np.linspace(0, n, p + 1)).astype(int)
    m = np.zeros((p, n))
    for i in range(p):
        m[i, edges[i] : edges[i + 1]] = 1.0 / (edges[i + 1] - edges[i])
    return m


class EgoObservation:
    """``obs_type="ego"``: local deficit window, pooled global deficit and target maps, position."""

    @staticmethod
    def parts(model) -> dict:
        """The boxes by key, in the flat order."""
        r, (px, py) = ego_layout(model.config)
        w = 2 * r + 1
        n_pos = 4 if model.config.dynamics == "dubins" else 2
        return {
            "position": spaces.Box(-1.0, 1.0, (n_pos,), np.float32),
            "local_deficit": spaces.Box(0.0, 1.0, (w * w,), np.float32),
            "global_deficit": spaces.Box(0.0, 1.0, (px * py,), np.float32),
            "global_target": spaces.Box(0.0, 1.0, (px * py,), np.float32),
            **{f"global_{k}": spaces.Box(*OBS_KEYS[k], (px * py,), np.float32) for k in model.config.obs_keys},
        }

    @staticmethod
    def space(model) -> spaces.Dict:
        return spaces.Dict(EgoObservation.parts(model))

    @staticmethod
    def _constants(model):
        """Per-model constants, built once: window offsets, pooling matrices (on the model's backend)."""
        cache = getattr(model, "_ego_cache", None)
        if cache is not None:
            return cache
        r, (px, py) = ego_layout(model.config)
        nx, ny = model.grid.shape
        px_m, py_m = _pool_matrix(nx, px), _pool_matrix(ny, py).T
        if model.xp is not np:
            t = model.xp.as_tensor
            px_m = t(px_m, dtype=model.dtype, device=model.device)
            py_m = t(py_m, dtype=model.dtype, device=model.device)
            offs = model.xp.arange(2 * r + 1, device=model.device)
        else:
            px_m, py_m = px_m.astype(model._np_dtype), py_m.astype(model._np_dtype)
            offs = np.arange(2 * r + 1)
        cache = (r, px_m, py_m, offs, np.array(model.grid.cell_size), model.grid.low, model.grid.high)
        model._ego_cache = cache
        return cache

    @staticmethod
    def observe(model, state) -> dict:
        xp = model.xp
        r, px_m, py_m, offs, cell, lo, hi = EgoObservation._constants(model)
        B = len(state.x)
        nx, ny = model.grid.shape
        torch = xp is not np
        if torch:
            deficit = (state.q_target - state.q).clamp_(min=0.0)
            import torch.nn.functional as F

            padded = F.pad(deficit, (r, r, r, r))
            x = state.x
            lo_t = xp.as_tensor(lo, dtype=x.dtype, device=x.device)
            hi_t = xp.as_tensor(hi, dtype=x.dtype, device=x.device)
            cell_t = xp.as_tensor(cell, dtype=x.dtype, device=x.device)
            ix = ((x[:, 0] - lo_t[0]) / cell_t[0]).floor().long().clamp(0, nx - 1)
            iy = ((x[:, 1] - lo_t[1]) / cell_t[1]).floor().long().clamp(0, ny - 1)
            rows = xp.arange(B, device=x.device)[:, None, None]
            pos = ((x[:, :2] - lo_t) / (hi_t - lo_t) * 2.0 - 1.0).clamp(-1.0, 1.0)
            if model.config.dynamics == "dubins":
                pos = xp.cat([pos, xp.cos(x[:, 2:3]), xp.sin(x[:, 2:3])], 1)
        else:
            deficit = np.maximum(state.q_target - state.q, 0.0)
            padded = np.pad(deficit, ((0, 0), (r, r), (r, r)))
            x = np.asarray(state.x)
            ix = np.clip(np.floor((x[:, 0] - lo[0]) / cell[0]).astype(np.int64), 0, nx - 1)
            iy = np.clip(np.floor((x[:, 1] - lo[1]) / cell[1]).astype(np.int64), 0, ny - 1)
            rows = np.arange(B)[:, None, None]
            pos = np.clip((x[:, :2] - lo) / (hi - lo) * 2.0 - 1.0, -1.0, 1.0)
            if model.config.dynamics == "dubins":
                pos = np.concatenate([pos, np.cos(x[:, 2:3]), np.sin(x[:, 2:3])], 1)
        # padded index of cell ix + k - r is ix + k: the window is padded[ix : ix + 2r + 1]
        local = padded[rows, (ix[:, None] + offs)[:, :, None], (iy[:, None] + offs)[:, None, :]]
        g_def = px_m @ deficit @ py_m
        g_tgt = px_m @ state.q_target @ py_m
        parts = {
            "position": pos,
            "local_deficit": local.reshape(B, -1),
            "global_deficit": g_def.reshape(B, -1),
            "global_target": g_tgt.reshape(B, -1),
        }
        for k, v in _extra_maps(model, state).items():
            v = v if torch else np.asarray(v, dtype=model._np_dtype)
            if torch:
                v = xp.as_tensor(v, dtype=model.dtype, device=model.device)
            parts[f"global_{k}"] = (px_m @ v @ py_m).reshape(B, -1)
        if torch:
            f32 = xp.float32
            out = {k: v.to(f32) for k, v in parts.items()}
            for k in ("local_deficit", "global_deficit", "global_target"):
                out[k].clamp_(0.0, 1.0)  # a pooled mean of values <= 1 can round just above 1
            return out
        out = {k: np.asarray(v, dtype=np.float32) for k, v in parts.items()}
        for k in ("local_deficit", "global_deficit", "global_target"):
            np.clip(out[k], 0.0, 1.0, out=out[k])
        return out


def ego_from_dict(model, observation: dict) -> dict:
    """The ``ego`` observation of a (batched) ``dict`` observation of the same task.

    ``model`` is a :class:`~clarity_gym.envs.coverage.CoverageModel` (numpy) of the task; the ``dict``
    observation holds the robot state and both maps, which is all :class:`EgoObservation` reads.
    """
    x = np.asarray(observation["state"], dtype=np.float64)
    B = len(x)
    shape = (B, *model.grid.shape)
    q = np.asarray(observation["clarity"], dtype=model._np_dtype).reshape(shape)
    qt = np.asarray(observation["target"], dtype=model._np_dtype).reshape(shape)
    missing = [k for k in model.config.obs_keys if k not in observation]
    if missing:
        raise ValueError(f"the ego observation needs {missing} in the dict observation: make the dict env with obs_keys={missing}")
    Q = np.asarray(observation["decay"], dtype=np.float64).reshape(shape) if "decay" in model.config.obs_keys else None
    mu = np.asarray(observation["estimate"], dtype=np.float64).reshape(shape) if "estimate" in model.config.obs_keys else None
    out = EgoObservation.observe(model, SimpleNamespace(x=x, q=q, q_target=qt, Q=Q, mu=mu))
    if getattr(model, "battery", None) is not None:  # the battery's entries, the offset scaled as the ego view's
        out["soc"] = np.asarray(observation["soc"], np.float32).reshape(B, -1)
        off = np.asarray(observation["station"], np.float64).reshape(B, -1, 2) * (2.0 / model.battery._extent)
        out["station"] = np.clip(off, -2.0, 2.0).astype(np.float32).reshape(B, -1)
    return out


# ----------------------------------------------------------------------------- per-robot views
def robot_observation_parts(model) -> dict:
    """The boxes of one robot's view by key, in the flat order (see :func:`robot_observation_space`)."""
    N = model.n_robots
    lo, hi = model.state_low.astype(np.float32), model.state_high.astype(np.float32)
    if model.config.obs_type in EGO_TYPES:
        parts = EgoObservation.parts(model.ego_model)
        if N > 1:
            parts["others"] = spaces.Box(-2.0, 2.0, (2 * (N - 1),), np.float32)
        return {**parts, **_battery_parts(model, 1, scaled=True)}
    cells = (model._cells,)
    parts = {"state": spaces.Box(lo, hi, dtype=np.float32)}
    if N > 1:
        parts["others"] = spaces.Box(np.tile(lo, N - 1), np.tile(hi, N - 1), dtype=np.float32)
    parts["clarity"] = spaces.Box(0.0, 1.0, cells, np.float32)
    parts["target"] = spaces.Box(0.0, 1.0, cells, np.float32)
    parts.update({k: spaces.Box(*OBS_KEYS[k], cells, np.float32) for k in model.config.obs_keys})
    return {**parts, **_battery_parts(model, 1, scaled=False)}


def robot_observation_space(model) -> spaces.Space:
    """One robot's observation (the PettingZoo env's and the robot-rows vector env's): ``"ego"``: its ego
    view (:class:`EgoObservation`) and, in a team, ``others`` (the other robots' scaled offsets);
    ``"dict"``: its ``state``, the ``others``' states, the map it holds, the target and the ``obs_keys`` maps.
    ``"flat"`` / ``"ego_flat"``: that ``dict`` / ``ego`` view as one float32 ``Box``, keys in the order of
    :func:`robot_observation_parts` (``model.robot_flat_layout()``)."""
    parts = robot_observation_parts(model)
    return flat_space(parts) if model.config.obs_type in FLAT_TYPES else spaces.Dict(parts)


def robot_flat_layout(model) -> list[tuple[str, slice]]:
    """``[(key, slice)]`` of one robot's flat view: of its ``dict`` view (``obs_type`` ``"dict"``, ``"flat"``)
    or of its ego view (``"ego"``, ``"ego_flat"``)."""
    return layout(robot_observation_parts(model))


def concat_observation_space(model) -> spaces.Space:
    """Every robot's own observation space (:func:`robot_observation_space`), concatenated robot by robot
    (key by key; a flat view: the robots' vectors one after the other)."""
    N = model.n_robots
    own = robot_observation_space(model)
    if isinstance(own, spaces.Box):
        return spaces.Box(np.tile(own.low, N), np.tile(own.high, N), dtype=np.float32)
    return spaces.Dict(
        {k: spaces.Box(np.tile(s.low, N), np.tile(s.high, N), dtype=np.float32) for k, s in own.items()}
    )


def _expand(a, shape):
    """``a`` broadcast to ``shape`` (a view), numpy or torch."""
    return np.broadcast_to(a, shape) if isinstance(a, np.ndarray) else a.expand(shape)


def observe_robots(model, state):
    """Every robot's own observation, arrays ``(B, N, ...)`` float32 (see :func:`robot_observation_space`);
    ``"flat"`` / ``"ego_flat"``: one array ``(B, N, n)``, the ``dict`` / ``ego`` view flattened."""
    out = _robot_views(model, state)
    if model.config.obs_type in FLAT_TYPES:
        return flatten(out, robot_observation_parts(model))
    return out


def _robot_views(model, state) -> dict:
    """Every robot's own ``dict`` or ego view, arrays ``(B, N, ...)`` float32.

    ``"ego"``: the ego view of the robot on the map it holds, and ``others``: the other robots' positions
    relative to it (``2 (p_j - p_i) / (high - low)``), nearest first. ``"dict"``: its state, the others'
    states (in robot order), the map it holds and the target. With ``obs_keys``, the ``decay`` and
    ``estimate`` maps (the same for every robot): ``"dict"`` flat, ``"ego"`` pooled. numpy arrays or torch
    tensors (the model's backend).
    """
    B, N, n = state.x.shape
    cells = model.grid.shape
    x = state.x
    maps = state.q if model.sensing.mode == "range" else _expand(state.q[:, None], (B, N, *cells))
    if model.config.obs_type in EGO_TYPES:
        if N == 1:  # the robot's own map and state: no copies
            flat = SimpleNamespace(x=x.reshape(B, n), q=state.q.reshape(B, *cells), q_target=state.q_target,
                                   Q=getattr(state, "Q", None), mu=getattr(state, "mu", None))
        else:
            def per_robot(a):  # a team's map (B, nx, ny) as every robot's (B * N, nx, ny)
                return None if a is None else _expand(a[:, None], maps.shape).reshape(B * N, *cells)

            flat = SimpleNamespace(x=x.reshape(B * N, n), q=maps.reshape(B * N, *cells), q_target=per_robot(state.q_target),
                                   Q=per_robot(getattr(state, "Q", None)), mu=per_robot(getattr(state, "mu", None)))
        out = {k: v.reshape(B, N, -1) for k, v in EgoObservation.observe(model.ego_model, flat).items()}
        if N > 1:
            out["others"] = _relative_positions(model, x)
        if model.battery is not None:
            out.update(model.battery.views(state, scaled=True))
        return out
    if model.device is not None:
        f32 = model.xp.float32
        lo = model.xp.as_tensor(model.state_low, dtype=f32, device=model.device)
        hi = model.xp.as_tensor(model.state_high, dtype=f32, device=model.device)
        s = x.to(f32).clamp_(lo, hi)
        out = {"state": s}
        if N > 1:
            keep = [[j for j in range(N) if j != i] for i in range(N)]
            out["others"] = s[:, model.xp.as_tensor(keep, device=model.device)].reshape(B, N, -1)
        out["clarity"] = maps.reshape(B, N, -1).to(f32)
        out["target"] = state.q_target.reshape(B, 1, -1).to(f32).expand(B, N, model._cells).contiguous()
        for k, v in _extra_maps(model, state).items():
            v = model.xp.as_tensor(v, device=model.device).expand(B, *cells).reshape(B, 1, -1).to(f32)
            out[k] = v.expand(B, N, -1).contiguous()
        if model.battery is not None:
            out.update(model.battery.views(state, scaled=False))
        return out
    s = x.astype(np.float32)
    np.minimum(np.maximum(s, model.state_low.astype(np.float32)), model.state_high.astype(np.float32), out=s)
    out = {"state": s}
    if N > 1:
        others = np.stack([np.delete(s, i, axis=1) for i in range(N)], 1)
        out["others"] = others.reshape(B, N, -1)
    out["clarity"] = maps.reshape(B, N, -1).astype(np.float32)
    out["target"] = np.broadcast_to(state.q_target.reshape(B, 1, -1), (B, N, model._cells)).astype(np.float32)
    for k, v in _extra_maps(model, state).items():
        v = np.broadcast_to(v, (B, *cells)).reshape(B, -1).astype(np.float32)
        out[k] = np.repeat(v[:, None], N, axis=1)
    if model.battery is not None:
        out.update(model.battery.views(state, scaled=False))
    return out


def _relative_positions(model, x):
    """``(B, N, 2 (N - 1))``: for each robot the others' scaled offsets, nearest first."""
    B, N = x.shape[:2]
    scale = 2.0 / (model._pos_high - model._pos_low)
    torch = not isinstance(x, np.ndarray)
    if torch:
        scale = model.xp.as_tensor(scale, dtype=x.dtype, device=x.device)
    d = (x[:, None, :, :2] - x[:, :, None, :2]) * scale  # [b, i, j] = p_j - p_i
    dist = (d * d).sum(-1)
    eye = np.arange(N)
    dist[:, eye, eye] = float("inf")
    if torch:
        order = dist.argsort(dim=2, stable=True)[:, :, : N - 1]
        near = d.gather(2, order[..., None].expand(B, N, N - 1, 2))
        return near.clamp(-2.0, 2.0).reshape(B, N, -1).to(model.xp.float32)
    order = np.argsort(dist, axis=2, kind="stable")[:, :, : N - 1]
    near = np.take_along_axis(d, order[..., None], axis=2)
    return np.clip(near, -2.0, 2.0).reshape(B, N, -1).astype(np.float32)


class RobotsEgoObservation:
    """``obs_type="ego"`` of the model: every robot's ego view (:func:`observe_robots`), concatenated robot
    by robot (one robot: its :class:`EgoObservation`)."""

    @staticmethod
    def parts(model) -> dict:
        """The boxes by key (every robot's part of a key one after the other), in the flat order."""
        N = model.n_robots
        return {k: spaces.Box(np.tile(s.low, N), np.tile(s.high, N), dtype=np.float32)
                for k, s in robot_observation_parts(model).items()}

    @staticmethod
    def space(model) -> spaces.Dict:
        return spaces.Dict(RobotsEgoObservation.parts(model))

    @staticmethod
    def observe(model, state) -> dict:
        B = len(state.x)
        return {k: v.reshape(B, -1) for k, v in _robot_views(model, state).items()}


#: Observation types by name (``obs_type`` config key).
OBS_TYPES: dict[str, Any] = {
    "dict": DictObservation,
    "ego": RobotsEgoObservation,
    "flat": FlatObservation(DictObservation),
    "ego_flat": FlatObservation(RobotsEgoObservation),
}


def flat_type(obs_type: str) -> str:
    """The flat observation type with the content of ``obs_type`` (``"dict"`` -> ``"flat"``, ``"ego"`` ->
    ``"ego_flat"``; a flat type is its own)."""
    return "ego_flat" if obs_type in EGO_TYPES else "flat"
