"""A sweep's spec (the TOML format is in :mod:`clarity_gym.evaluation.sweep`), read and checked into a
:class:`SweepSpec`; its policy specs and swept columns; :class:`Cell`, one env config and one policy spec."""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from ..policy_file import check_spec_from_file
from ..toml_spec import check_keys, check_values, one_of, read_toml, seed_range, spec_error, spec_int
from .chunks import DEFAULT_CHUNK

__all__ = ["Cell", "SweepSpec", "load_spec", "n_policy_specs", "policy_specs", "swept_keys"]

_KIND = "sweep spec"
_TOP_KEYS = {"env", "seeds", "seed_start", "steps", "mode", "samples", "sample_seed", "chunk", "metric", "heatmap",
             "config", "sweep", "policies"}


@dataclass
class SweepSpec:
    env_id: str
    seeds: Sequence[int]  #: a list, or a ``range`` for a count
    policies: dict[str, dict]  #: policy name -> options (a list: swept)
    env: dict = field(default_factory=dict)  #: fixed overrides
    sweep: dict = field(default_factory=dict)  #: swept keys -> list of values or {low, high, log, integer}
    max_steps: int | None = None
    mode: str = "grid"
    samples: int = 10
    sample_seed: int = 0
    chunk: int = DEFAULT_CHUNK
    metric: str | None = None
    heatmap: list[str] | None = None


@dataclass
class Cell:
    """One env config (``env_kwargs``: the fixed and swept overrides) and one policy ``spec``;
    ``values``: its swept env keys, ``policy`` (the spec) and ``policy.<option>`` columns; ``key``: the hash
    of its full config."""

    env_kwargs: dict
    spec: str
    values: dict
    key: str = ""


def _err(where: str, what: str) -> ValueError:
    return spec_error(_KIND, where, what)


def _int(where, key, v, low):
    return spec_int(_KIND, where, key, v, low)


def _tuples(v):
    """TOML arrays as tuples (env configs take tuples), nested too."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def load_spec(path: Path | str) -> SweepSpec:
    """Read and check a spec file; ``ValueError`` naming the file and the key otherwise."""
    d = read_toml(path)
    where = repr(str(path))
    check_keys(_KIND, where, d, _TOP_KEYS)
    env_id, fixed = d.get("env"), d.get("config", {})
    if not isinstance(env_id, str) or not env_id:
        raise _err(where, f"needs env = \"ENV_ID\", got {env_id!r}")
    _check_env_id(where, env_id)
    if not isinstance(fixed, dict):
        raise _err(where, f"[config] must be a table of env config overrides, got {fixed!r}")
    seeds = d.get("seeds", 10)
    if isinstance(seeds, list):
        if not seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
            raise _err(where, f"'seeds' must be a count or a list of integers >= 0, got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise _err(where, f"'seeds' lists a seed twice: {seeds!r}")
        seeds = list(seeds)
    else:
        seeds = seed_range(_KIND, where, d, "seeds", "seed_start", 10, 0)
    spec = SweepSpec(env_id, seeds, {}, fixed)
    if "steps" in d:
        spec.max_steps = _int(where, "steps", d["steps"], 1)
    spec.mode = one_of(_KIND, where, "mode", d.get("mode", "grid"), ("grid", "random"))
    spec.samples = _int(where, "samples", d.get("samples", 10), 1)
    spec.sample_seed = _int(where, "sample_seed", d.get("sample_seed", 0), 0)
    spec.chunk = _int(where, "chunk", d.get("chunk", DEFAULT_CHUNK), 1)
    spec.metric = d.get("metric")
    if spec.metric is not None and not isinstance(spec.metric, str):
        raise _err(where, f"'metric' must be a column name, got {spec.metric!r}")
    sweep = d.get("sweep", {})
    if not isinstance(sweep, dict):
        raise _err(where, f"[sweep] must be a table of key = [values], got {sweep!r}")
    for key, vals in sweep.items():
        if isinstance(vals, dict) and spec.mode != "random":
            raise _err(where, f"[sweep] {key}: a range {vals!r} needs mode = \"random\"; a grid lists values")
        check_values(_KIND, where, "[sweep]", key, vals, "a non-empty list of values")
        if key in fixed:
            raise _err(where, f"{key!r} is both fixed ([config]) and swept ([sweep])")
    spec.sweep = {k: v if isinstance(v, dict) else [_tuples(x) for x in v] for k, v in sweep.items()}
    spec.env = {k: _tuples(v) for k, v in fixed.items()}
    spec.policies = _policies(where, d.get("policies"))
    if "heatmap" in d:
        hm = d["heatmap"]
        if not (isinstance(hm, list) and len(hm) == 2 and all(isinstance(k, str) for k in hm)):
            raise _err(where, f"'heatmap' must name two swept keys, got {hm!r}")
        spec.heatmap = hm
    return spec


def _check_env_id(where, env_id: str) -> None:
    """A registered env id (``module:Id``, which gymnasium would import, is refused)."""
    import gymnasium as gym

    import clarity_gym  # noqa: F401  (registers the env ids)

    if ":" in env_id or env_id not in gym.registry:
        raise _err(where, f"env {env_id!r} is not a registered env id; registered: {sorted(clarity_gym.ENV_IDS)}")


#: A policy name, an option name.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def _check_spec_text(where, spec: str) -> None:
    """A policy spec of a spec file names no code: a plain name, no ``trust`` option, no ``.zip``."""
    try:
        if not _NAME.fullmatch(spec.partition(":")[0]):
            raise ValueError(spec)
        check_spec_from_file(spec, where)  # the rule for every spec read from a file
    except ValueError:
        raise _err(where, f"policy {spec!r}: a spec file names registered policies and plain options, never "
                          "'trust' or a pickled '.zip' (those run code)") from None


def _policies(where, p) -> dict[str, dict]:
    if p is None:
        raise _err(where, "needs policies = [\"greedy\", ...] or a [policies] table")
    if isinstance(p, list):
        if not p or not all(isinstance(s, str) and s for s in p):
            raise _err(where, f"'policies' must list policy specs, got {p!r}")
        for s in p:
            _check_spec_text(where, s)
        return {s: {} for s in p}
    if not isinstance(p, dict) or not p:
        raise _err(where, f"[policies] must map policy names to option tables, got {p!r}")
    for name, opts in p.items():
        if not isinstance(opts, dict):
            raise _err(where, f"[policies] {name} must be a table of options, got {opts!r}")
        _check_spec_text(where, name)
        for k, v in opts.items():
            if not _NAME.fullmatch(k) or k.lower() == "trust":
                raise _err(where, f"[policies] {name}: option {k!r} is not allowed in a spec file (a plain "
                                  "option name, never 'trust')")
            if isinstance(v, list) and not v:
                raise _err(where, f"[policies] {name}.{k}: a swept option lists at least one value, got []")
            for x in v if isinstance(v, list) else [v]:
                if isinstance(x, (list, dict)) or (isinstance(x, str) and any(c in x for c in ",:=;")):
                    raise _err(where, f"[policies] {name}.{k}: an option value is a number, a bool or a plain "
                                      f"word, got {x!r}")
    return {name: dict(opts) for name, opts in p.items()}


def policy_specs(policies: dict[str, dict]) -> list[tuple[str, dict]]:
    """``(spec, option columns)`` of every policy and combination of its swept options."""
    out = []
    for name, opts in policies.items():
        keys = list(opts)
        for combo in itertools.product(*([v] if not isinstance(v := opts[k], list) else v for k in keys)):
            chosen = dict(zip(keys, combo))
            spec = name + (":" + ",".join(f"{k}={v}" for k, v in chosen.items()) if chosen else "")
            out.append((spec, {f"policy.{k}": v for k, v in chosen.items() if isinstance(opts[k], list)}))
    return out


def n_policy_specs(policies: dict[str, dict]) -> int:
    """How many specs :func:`policy_specs` makes, counted, not made."""
    return sum(math.prod(len(v) if isinstance(v, list) else 1 for v in opts.values()) for opts in policies.values())


def swept_keys(spec: SweepSpec) -> list[str]:
    """Columns that vary across cells: swept env keys, ``policy`` (when more than one), swept options."""
    keys = [k for k, v in spec.sweep.items() if not isinstance(v, list) or len(v) > 1]
    if n_policy_specs(spec.policies) > 1:
        keys.append("policy")
    for opts in spec.policies.values():
        keys += [c for k, v in opts.items() if isinstance(v, list) and (c := f"policy.{k}") not in keys]
    return keys
