"""A team policy network shared by the robots (``team-net:PATH``): each robot's own view, and attention over
its neighbours, so that it is invariant to the order of the other robots and works for any team size.

**Features** (:class:`TeamFeatures`, from the team's ``dict`` observation): per robot, the coverage ego view
of the map it holds (``clarity_gym.envs.coverage.observations.EgoObservation``: position, local deficit window,
pooled deficit and target maps), two more pooled channels (the robot itself, and the number of its neighbours in
each block), and one token per neighbour, the ``K`` nearest other robots (within ``comm_radius`` under
``sharing="range"``, every robot else): its offset ``2 (p_j - p_i) / (high - low)`` and distance, with a mask.

**Network** (:class:`TeamNet`): a CNN over the four pooled channels (adaptively pooled to 4 x 4, so any
grid), a CNN over the local window (adaptively pooled to 8 x 8), the position; one hidden layer; then one
attention read over the neighbour tokens (a learned empty token for a robot alone); a head to the robot's
action in ``[-1, 1]`` (tanh). A residual net also reads a base team policy's action for the robot and adds
``2 tanh(...)`` to it (clipped to ``[-1, 1]``); a choosing net instead scores the base's move, ``choices - 2``
headings at full speed and hovering, and flies the best (the last layer starts at zero, so either starts as
its base).

**Files** (:func:`save_team_net`, :func:`load_team_net`): ``.safetensors`` weights and a JSON header of plain
numbers (the network's sizes, the env id and overrides it was trained on): nothing in it names code, and
every size is bounded before anything is built.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

__all__ = ["TeamFeatures", "TeamNet", "candidate_moves", "heading_moves", "load_team_net", "net_actions", "net_inputs", "save_team_net",
           "MAX_NEIGHBOURS"]

_FORMAT = "clarity_gym.team_net"
_VERSION = 1
#: Most neighbour tokens per robot.
MAX_NEIGHBOURS = 64
#: The network's size keys and their bounds, checked before anything is built.
_SIZE_KEYS = {"n_position": (2, 4), "width": (8, 1024), "token": (4, 256), "neighbours": (1, MAX_NEIGHBOURS),
              "local": (2, 32), "residual": (0, 1), "choices": (0, 34)}


class TeamFeatures:
    """Per-robot features of a team env's batched ``dict`` observation (see the module docstring)."""

    def __init__(self, config, neighbours: int = 7):
        from .envs.coverage.model import CoverageModel

        if not hasattr(config, "robot_config"):
            raise ValueError(f"team features need a team env's config, got a {type(config).__name__}")
        self.config = config
        self.k = int(neighbours)
        self.model = CoverageModel(dataclasses.replace(config, obs_type="ego"), dtype=np.float32)
        self.n_robots = config.n_robots
        self.grid = config.grid
        sp = self.model.robot_observation_space().spaces
        self.pool = _pool_shape(self.model)
        self.local = int(round(math.sqrt(sp["local_deficit"].shape[0])))
        self.n_position = sp["position"].shape[0]
        self.radius = config.comm_radius if config.sharing == "range" else math.inf
        self._scale = 2.0 / (self.grid.high - self.grid.low)

    def __call__(self, observation) -> dict:
        """``{glob (M, 4, px, py), local (M, 1, w, w), position (M, n), others (M, K, 3), mask (M, K)}``
        float32 numpy, ``M = B * n_robots`` (row ``b * N + i``: robot ``i`` of team ``b``)."""
        m, N = self.model, self.n_robots
        x = np.asarray(observation["state"], dtype=np.float64)
        B = len(x)
        x = x.reshape(B, N, -1)
        grid = self.grid.shape
        maps = (B, N, *grid) if self.config.sharing == "range" else (B, *grid)
        st = SimpleNamespace(
            x=x, q=np.asarray(observation["clarity"], dtype=np.float32).reshape(maps),
            q_target=np.asarray(observation["target"], dtype=np.float32).reshape(B, *grid),
            Q=np.asarray(observation["decay"], dtype=np.float32).reshape(B, *grid) if "decay" in observation else None,
            mu=None,
        )
        per = m.observe_robots(st)
        px, py = self.pool
        M = B * N
        off, dist, mask, near = self._neighbours(x[..., :2])  # (B, N, K, 2), (B, N, K) twice, (B, N, N)
        cell = self._pool_index(x[..., :2])  # (B, N) block of each robot
        glob = np.zeros((B, N, 4, px * py), np.float32)
        glob[:, :, 0] = per["global_deficit"]
        glob[:, :, 1] = per["global_target"]
        b_idx, n_idx = np.meshgrid(np.arange(B), np.arange(N), indexing="ij")
        glob[b_idx, n_idx, 2, cell] = 1.0
        counts = np.zeros((B, N, px * py), np.float32)
        np.add.at(counts, (np.arange(B)[:, None, None], np.arange(N)[None, :, None], cell[:, None, :]), near)
        glob[:, :, 3] = counts
        others = np.concatenate([off, dist[..., None]], -1).astype(np.float32)
        return {
            "glob": glob.reshape(M, 4, px, py),
            "local": per["local_deficit"].reshape(M, 1, self.local, self.local).astype(np.float32),
            "position": per["position"].reshape(M, -1).astype(np.float32),
            "others": others.reshape(M, self.k, 3),
            "mask": mask.reshape(M, self.k),
        }

    def _neighbours(self, p):
        """Offsets, distances and mask of each robot's ``K`` nearest neighbours, and ``near (B, N, N)``:
        robot ``j`` is a neighbour of robot ``i`` (not itself; within ``comm_radius`` if ranged)."""
        B, N, _ = p.shape
        diff = p[:, None, :, :] - p[:, :, None, :]  # (B, N, N, 2): j relative to i
        rel = diff * self._scale
        d_phys = np.sqrt((diff**2).sum(-1))
        near = d_phys <= self.radius
        near[:, np.arange(N), np.arange(N)] = False
        d_sort = np.where(near, d_phys, np.inf)
        order = np.argsort(d_sort, axis=-1, kind="stable")[..., : self.k]  # (B, N, <=K)
        k = order.shape[-1]
        off = np.zeros((B, N, self.k, 2))
        dist = np.zeros((B, N, self.k))
        mask = np.zeros((B, N, self.k), np.float32)
        off[..., :k, :] = np.take_along_axis(rel, order[..., None], 2)
        dist[..., :k] = np.take_along_axis(np.sqrt((rel**2).sum(-1)), order, 2)
        mask[..., :k] = np.take_along_axis(near, order, 2)
        off *= mask[..., None]
        dist *= mask
        return off, dist, mask, near

    def _pool_index(self, p):
        px, py = self.pool
        u = (p - self.grid.low) / (self.grid.high - self.grid.low)
        i = np.clip((u[..., 0] * px).astype(int), 0, px - 1)
        j = np.clip((u[..., 1] * py).astype(int), 0, py - 1)
        return i * py + j


def _pool_shape(model):
    from .envs.coverage.observations import ego_layout

    return ego_layout(model.ego_model.config)[1]


def _torch_net():
    import torch
    from torch import nn

    class TeamNet(nn.Module):
        """The shared robot policy (see the module docstring); ``forward`` takes :class:`TeamFeatures`'
        arrays as tensors and returns actions ``(M, 2)`` in ``[-1, 1]``."""

        def __init__(self, n_position: int = 2, width: int = 128, token: int = 32, neighbours: int = 7, local: int = 8,
                     residual: int = 0, choices: int = 0):
            super().__init__()
            if choices and not residual:
                raise ValueError("a team net that chooses among its base's move and headings needs residual=1")
            self.sizes = {"n_position": n_position, "width": width, "token": token, "neighbours": neighbours, "local": local,
                          "residual": int(residual), "choices": int(choices)}
            self.residual, self.choices = bool(residual), int(choices)
            self.glob = nn.Sequential(
                nn.Conv2d(4, 16, 3, padding=1), nn.ReLU(), nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
                nn.AdaptiveAvgPool2d(4), nn.Flatten())
            self.loc = nn.Sequential(
                nn.AdaptiveAvgPool2d(local), nn.Conv2d(1, 16, 3, padding=1), nn.ReLU(),
                nn.Conv2d(16, 16, 3, stride=2, padding=1), nn.ReLU(), nn.Flatten())
            loc_out = 16 * ((local + 1) // 2) ** 2
            self.trunk = nn.Sequential(nn.Linear(32 * 16 + loc_out + n_position + 2 * self.residual, width), nn.ReLU())
            self.tok = nn.Sequential(nn.Linear(3, token), nn.ReLU(), nn.Linear(token, token))
            self.query = nn.Linear(width, token)
            self.empty = nn.Parameter(torch.zeros(1, 1, token))  # the token a robot without neighbours reads
            self.head = nn.Sequential(nn.Linear(width + token, width), nn.ReLU(), nn.Linear(width, self.choices or 2))
            if self.residual:  # a residual or choosing net starts as its base policy
                nn.init.zeros_(self.head[-1].weight)
                nn.init.zeros_(self.head[-1].bias)

        def forward(self, glob, local, position, others, mask, base=None):
            """Actions in ``[-1, 1]``; a residual net's ``base + 2 tanh(...)`` (clip it to act); a choosing
            net's logits over :func:`candidate_moves`."""
            inputs = [self.glob(glob), self.loc(local), position] + ([base] if self.residual else [])
            h = self.trunk(torch.cat(inputs, 1))
            t = torch.cat([self.empty.expand(len(h), 1, -1), self.tok(others)], 1)  # (M, 1 + K, token)
            valid = torch.cat([torch.ones_like(mask[:, :1]), mask], 1) > 0
            logits = (t @ self.query(h)[:, :, None])[..., 0] / math.sqrt(t.shape[-1])
            w = torch.softmax(logits.masked_fill(~valid, -1e9), 1)
            msg = (w[..., None] * t).sum(1)
            out = self.head(torch.cat([h, msg], 1))
            if self.choices:
                return out
            return base + 2.0 * torch.tanh(out) if self.residual else torch.tanh(out)

    return TeamNet


def TeamNet(**sizes):
    """A :class:`TeamNet` module (torch is imported on first use)."""
    return _torch_net()(**sizes)


def heading_moves(n: int) -> np.ndarray:
    """``(n + 1, 2)``: ``n`` unit moves at angles ``2 pi k / n`` (full speed), then hovering."""
    angles = 2 * np.pi * np.arange(n) / n
    return np.concatenate([np.stack([np.cos(angles), np.sin(angles)], 1), np.zeros((1, 2))])


def candidate_moves(base, choices: int) -> np.ndarray:
    """``(M, choices, 2)``: the moves a choosing net picks from: the base policy's, ``choices - 2`` headings
    at full speed, hovering."""
    base = np.asarray(base, dtype=np.float32)
    fixed = heading_moves(choices - 2).astype(np.float32)
    return np.concatenate([base[:, None], np.broadcast_to(fixed, (len(base), *fixed.shape))], 1)


#: The inputs of :class:`TeamNet`, in order (``base``: a residual net's base actions ``(M, 2)``).
INPUTS = ("glob", "local", "position", "others", "mask", "base")


def net_inputs(features: TeamFeatures, base, observation, state):
    """``(inputs, base state)``: :class:`TeamFeatures` of a batched team ``observation``, with a residual
    net's base policy's actions for every robot as ``inputs["base"]`` ``(M, 2)`` (``base`` a team policy
    object acting from ``state``, or ``None``)."""
    f = features(observation)
    if base is not None:
        a, state = base.act(observation, state)
        f["base"] = np.asarray(a, dtype=np.float32).reshape(len(f["position"]), -1)
    return f, state


def net_actions(net, features: dict):
    """Actions ``(M, 2)`` numpy in ``[-1, 1]`` of ``net`` on :class:`TeamFeatures`' arrays (and, for a
    residual net, ``features["base"]``), without gradients."""
    import torch

    with torch.no_grad():
        t = [torch.as_tensor(features[k]) if k in features else None for k in INPUTS]
        out = net(*t)
        if net.choices:
            cand = candidate_moves(features["base"], net.choices)
            return cand[np.arange(len(cand)), out.argmax(1).numpy()]
        return out.clamp(-1.0, 1.0).numpy()


def save_team_net(net, path, *, env_id: str, env_kwargs: dict | None = None, base: str | None = None,
                  extra: dict | None = None) -> Path:
    """Write ``net`` to ``path`` (``.safetensors``): its weights and a header of plain numbers and strings
    (``base``: the spec of a residual net's base policy, a team baseline)."""
    from safetensors.torch import save_file

    from .policy_data import plain

    if bool(base) != net.residual:
        raise ValueError(f"a residual team net needs its base policy's spec and only it has one, got base={base!r}")
    header = {"format": _FORMAT, "version": _VERSION, "sizes": dict(net.sizes), "env_id": env_id, "base": base,
              "env_kwargs": plain(dict(env_kwargs or {}), "env_kwargs"), "extra": plain(dict(extra or {}), "extra")}
    path = Path(path)
    path = path if path.suffix == ".safetensors" else path.with_suffix(".safetensors")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in net.state_dict().items()}
    save_file(tensors, str(tmp), metadata={_FORMAT: json.dumps(header, sort_keys=True)})
    tmp.replace(path)
    return path


def read_header(path) -> dict:
    """The checked header of a team-net file (``ValueError`` naming the file for anything else)."""
    from safetensors import safe_open

    from .policy_data import unplain
    from .policy_file import check_spec_from_file

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"team-net file {str(p)!r} does not exist")
    try:
        with safe_open(str(p), framework="pt") as f:
            meta = f.metadata() or {}
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same error
        raise ValueError(f"{p}: not a safetensors file ({type(e).__name__})") from None
    if _FORMAT not in meta:
        raise ValueError(f"{p}: not a team-net file (no {_FORMAT!r} header)")
    try:
        h = json.loads(meta[_FORMAT])
    except ValueError:
        raise ValueError(f"{p}: its team-net header is not JSON") from None
    if not isinstance(h, dict) or h.get("format") != _FORMAT or h.get("version") != _VERSION:
        raise ValueError(f"{p}: team-net header of an unknown format or version")
    sizes = h.get("sizes")
    if not isinstance(sizes, dict) or set(sizes) != set(_SIZE_KEYS):
        raise ValueError(f"{p}: team-net sizes must be {sorted(_SIZE_KEYS)}, got {sizes!r}")
    for key, (lo, hi) in _SIZE_KEYS.items():
        v = sizes[key]
        if not (isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi):
            raise ValueError(f"{p}: team-net size {key!r} must be an integer in [{lo}, {hi}], got {v!r}")
    if not isinstance(h.get("env_id"), str):
        raise ValueError(f"{p}: team-net header names no env id")
    env_kwargs = unplain(h.get("env_kwargs") or {})
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"{p}: team-net env_kwargs must be a table")
    base = h.get("base")
    if sizes["choices"] and (not sizes["residual"] or sizes["choices"] < 3):
        raise ValueError(f"{p}: team-net choices must be 0, or 3 or more with residual=1, got {sizes['choices']!r}")
    if bool(sizes["residual"]) != (base is not None):
        raise ValueError(f"{p}: a residual team net names its base policy and only it does, got base={base!r}")
    if base is not None:
        base = check_spec_from_file(base, f"{p} base")
    return {"sizes": sizes, "env_id": h["env_id"], "env_kwargs": env_kwargs, "base": base,
            "extra": unplain(h.get("extra") or {})}


def load_team_net(path):
    """``(net, header)`` of a team-net file: the network built from the header's checked sizes, then its
    weights loaded strictly (a missing, extra or misshaped tensor is a ``ValueError``)."""
    from safetensors.torch import load_file

    header = read_header(path)
    net = TeamNet(**header["sizes"])
    try:
        net.load_state_dict(load_file(str(path)), strict=True)
    except RuntimeError as e:
        raise ValueError(f"{path}: its weights do not fit the team net of its header: {str(e).splitlines()[0]}") from None
    net.eval()
    return net, header
