"""Scale-out on Ray (the optional extra ``clarity-gym[ray]``), in one import: the connection and evaluation
chunks as Ray tasks (:mod:`clarity_gym.ray_backend`: :func:`connect`, :class:`RayExecutor`) and
hyper-parameter searches with Ray Tune (:mod:`clarity_gym.tune`: :func:`tune_search`).
"""

from __future__ import annotations

from .ray_backend import INSTALL, RayExecutor, connect, ray_executor, require_ray
from .tune import TuneOutcome, TuneSpec, check_tune, load_tune_spec, tune_search

__all__ = ["INSTALL", "RayExecutor", "TuneOutcome", "TuneSpec", "check_tune", "connect", "load_tune_spec",
           "ray_executor", "require_ray", "tune_search"]
