"""The oracle cache never loses a finished solve: a cache that cannot be read or written is a warning
and a re-solve (or an unstored result), and ``cache_dir=X`` means what ``CLARITY_GYM_CACHE=X`` means."""

import errno

import pytest
import torch

from clarity_gym.dynamics import SingleIntegrator
from clarity_gym.oracle import OracleGrid, PerceivabilityProblem, SolverSettings, solve
from clarity_gym.oracle import cache as oracle_cache
from clarity_gym.oracle.solver import solve_params
from clarity_gym.sensing import RegionSensor

FAST = SolverSettings(dt=0.25, progress=False, threads=1)
GRID = OracleGrid((7, 7), ((-3.0, 3.0), (-3.0, 3.0)), 5)


def problem():
    return PerceivabilityProblem(SingleIntegrator(2.0, "box"), RegionSensor())


@pytest.fixture(scope="module")
def clean():
    return solve(problem(), GRID, 1.0, FAST, cache=False)


def _path(root):
    return oracle_cache.cache_path(solve_params(problem(), GRID, 1.0, FAST), root)


def _same(vf, clean):
    assert torch.allclose(vf.values.float(), clean.values.float(), atol=1e-5)  # 16-bit cache quantum


def test_cache_dir_and_the_environment_variable_name_the_same_folder(tmp_path, monkeypatch):
    params = solve_params(problem(), GRID, 1.0, FAST)
    monkeypatch.setenv("CLARITY_GYM_CACHE", str(tmp_path))
    assert oracle_cache.cache_path(params) == oracle_cache.cache_path(params, tmp_path)
    solve(problem(), GRID, 1.0, FAST, cache_dir=tmp_path)
    monkeypatch.delenv("CLARITY_GYM_CACHE")
    monkeypatch.setenv("CLARITY_GYM_CACHE", str(tmp_path))
    assert solve(problem(), GRID, 1.0, FAST).info["cached"]  # found where cache_dir put it


def test_an_unwritable_cache_keeps_the_solve(tmp_path, clean):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.warns(RuntimeWarning, match="cannot store"):
        vf = solve(problem(), GRID, 1.0, FAST, cache_dir=blocker)  # the cache folder cannot be made
    _same(vf, clean)


def test_a_full_disk_keeps_the_solve(tmp_path, clean, monkeypatch):
    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(oracle_cache.torch, "save", full)
    with pytest.warns(RuntimeWarning, match="No space left"):
        vf = solve(problem(), GRID, 1.0, FAST, cache_dir=tmp_path)
    _same(vf, clean)
    assert not list(tmp_path.rglob("*.tmp"))  # no partial file left behind


@pytest.mark.parametrize("junk", ["tensor", "no_values", "wrong_shape", "directory", "garbage"])
def test_a_foreign_or_broken_entry_is_a_warning_and_a_re_solve(tmp_path, clean, junk):
    path = _path(tmp_path)
    path.parent.mkdir(parents=True)
    params = oracle_cache._canonical(solve_params(problem(), GRID, 1.0, FAST))
    if junk == "tensor":
        torch.save(torch.zeros(3), path)
    elif junk == "no_values":
        torch.save({"params": params, "horizon": 1.0}, path)
    elif junk == "wrong_shape":
        good = solve(problem(), GRID, 1.0, FAST, cache=False).to_payload()
        torch.save({**good, "values": good["values"][:, :5], "params": params}, path)
    elif junk == "directory":
        path.mkdir()
    else:
        path.write_bytes(b"\x00not a torch file")
    with pytest.warns(RuntimeWarning, match="oracle cache"):
        vf = solve(problem(), GRID, 1.0, FAST, cache_dir=tmp_path)
    assert vf.info["cached"] is False
    _same(vf, clean)
    if junk != "directory":  # the re-solve replaced the entry: the next call loads it
        assert solve(problem(), GRID, 1.0, FAST, cache_dir=tmp_path).info["cached"]


def _store_tampered(root, **changes):
    """A cache entry for the test problem whose payload has ``changes`` (tensors packed as the cache does)."""
    params = solve_params(problem(), GRID, 1.0, FAST)
    good = solve(problem(), GRID, 1.0, FAST, cache=False).to_payload()
    oracle_cache.store(params, {**good, **changes}, root)


@pytest.mark.parametrize("tamper", ["nan_values", "values_above_one", "times_decreasing", "times_nan",
                                    "times_short", "horizon_nan", "dt_negative", "control_out_of_range"])
def test_a_tampered_entry_with_matching_parameters_is_not_served(tmp_path, clean, tamper):
    good = solve(problem(), GRID, 1.0, FAST, cache=False).to_payload()
    v, t, b = good["values"].to(torch.int32).float() / 65535.0, good["times_to_go"], good["best_controls"]
    changes = {
        "nan_values": {"values": v.masked_fill(torch.zeros_like(v, dtype=torch.bool).index_fill_(0, torch.tensor([1]), True), float("nan"))},
        "values_above_one": {"values": v + 0.5},
        "times_decreasing": {"times_to_go": t.flip(0)},
        "times_nan": {"times_to_go": t.clone().index_fill_(0, torch.tensor([1]), float("nan"))},
        "times_short": {"times_to_go": t[:-1]},
        "horizon_nan": {"horizon": float("nan")},
        "dt_negative": {"dt": -0.25},
        "control_out_of_range": {"best_controls": b.clone().fill_(250)},
    }[tamper]
    _store_tampered(tmp_path, **changes)
    with pytest.warns(RuntimeWarning, match="oracle cache"):
        vf = solve(problem(), GRID, 1.0, FAST, cache_dir=tmp_path)
    assert vf.info["cached"] is False and torch.isfinite(vf.values.float()).all()
    _same(vf, clean)


@pytest.mark.parametrize("shape", [[10**12], [7, 7]])
def test_a_compressed_tensor_is_checked_before_it_is_inflated(tmp_path, clean, shape):
    import zlib

    bomb = zlib.compress(b"\0" * (64 << 20), 9)  # 64 MiB of zeros in about 64 KiB
    packed = {"zlib": torch.frombuffer(bytearray(bomb), dtype=torch.uint8), "dtype": "uint16", "shape": shape}
    with pytest.raises(ValueError, match="limit|does not hold"):
        oracle_cache._unpack(packed)
    # served through the cache: a warning and a re-solve
    path = _path(tmp_path)
    path.parent.mkdir(parents=True)
    params = oracle_cache._canonical(solve_params(problem(), GRID, 1.0, FAST))
    good = {k: oracle_cache._pack(v) for k, v in solve(problem(), GRID, 1.0, FAST, cache=False).to_payload().items()}
    torch.save({**good, "values": packed, "params": params}, path)
    with pytest.warns(RuntimeWarning, match="corrupt"):
        assert solve(problem(), GRID, 1.0, FAST, cache_dir=tmp_path).info["cached"] is False


def test_cache_files_follow_the_umask(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        solve(problem(), GRID, 1.0, FAST, cache_dir=tmp_path)
    finally:
        os.umask(old)
    (entry,) = (tmp_path / "oracle").glob("*.pt")
    assert stat.S_IMODE(entry.stat().st_mode) == 0o644  # readable by whoever shares CLARITY_GYM_CACHE


def test_the_suite_solves_into_a_temporary_cache_not_the_users():
    import os
    import tempfile
    from pathlib import Path

    folder = oracle_cache.default_cache_dir().resolve()
    assert Path(tempfile.gettempdir()).resolve() in folder.parents
    assert Path(os.path.expanduser("~")).resolve() / ".cache" not in folder.parents
