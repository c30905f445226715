"""clarity_gym.field.data: loading a user's record and using it as the truth field."""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from clarity_gym.field.data import DataTruth, load_field_data, ocean_temperature_path
from clarity_gym.grid import Grid

GRID = Grid((6, 5), ((0.0, 2.0), (-1.0, 1.0)))
SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "make_ocean_example.py"


def centres(shape, bounds):
    return Grid(shape, bounds).centers()


def linear_record(shape=(12, 10), frames=41, data_dt=0.5):
    """``f = 3 + 2 x - y + 0.7 t`` on the cell centres of ``shape`` cells tiling GRID's bounds."""
    c = centres(shape, GRID.bounds)
    t = np.arange(frames) * data_dt
    return 3.0 + 2.0 * c[..., 0] - c[..., 1] + 0.7 * t[:, None, None]


def test_linear_data_is_reproduced_at_cell_centres_and_step_times():
    truth = DataTruth(linear_record(), GRID, dt=0.1, horizon=2.0, data_dt=0.5, normalise=False)
    t = np.array([0.0, 0.13, 7.77, 20.0])
    c = GRID.centers()
    want = 3.0 + 2.0 * c[..., 0] - c[..., 1] + 0.7 * t[:, None, None]
    got = truth.at(t)
    assert got.shape == (4, 6, 5) and got.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(truth.to_units(got), got)


def test_coarser_data_holds_its_edge_values():
    data = np.arange(4.0).reshape(1, 2, 2).repeat(3, axis=0)  # [[0, 1], [2, 3]] at every time
    truth = DataTruth(data, Grid((4, 4)), dt=1.0, horizon=1.0, data_dt=1.0, normalise=False, splits=(1, 0, 0))
    m = truth.at(np.array([0.5]))[0]
    # the data's centres sit at 0.25 and 0.75: grid centres 0.125 and 0.875 lie beyond them
    np.testing.assert_allclose(m[[0, 0, 3, 3], [0, 3, 0, 3]], [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(m[1:3, 0], [0.5, 1.5])  # bilinear in between: x centres 0.375, 0.625


def test_normalise_gives_mean_zero_and_the_prior_variance():
    rng = np.random.default_rng(0)
    raw = 15.0 + 2.0 * rng.standard_normal((30, 8, 7))
    truth = DataTruth(raw, GRID, dt=1.0, horizon=5.0, data_dt=1.0, variance=2.5)
    frames = truth.at(np.arange(30.0))
    assert frames.mean() == pytest.approx(0.0, abs=1e-12)
    assert frames.var() == pytest.approx(2.5, rel=1e-12)
    raw_on_grid = DataTruth(raw, GRID, dt=1.0, horizon=5.0, data_dt=1.0, normalise=False).at(np.arange(30.0))
    np.testing.assert_allclose(truth.to_units(frames), raw_on_grid, atol=1e-12)
    assert truth.mean == pytest.approx(raw_on_grid.mean()) and truth.std == pytest.approx(raw_on_grid.std())


def test_start_ranges_keep_episodes_inside_disjoint_blocks():
    truth = DataTruth(linear_record(frames=201), GRID, dt=0.1, horizon=3.0, data_dt=0.5)
    assert truth.duration == 100.0 and truth.span == pytest.approx(3.0)
    blocks = [truth.start_range(s) for s in ("train", "val", "test")]
    assert blocks[0][0] == 0.0
    assert blocks[0][1] == pytest.approx(60.0 - 3.0) and blocks[1] == pytest.approx((60.0, 77.0))
    assert blocks[2][1] + truth.span == pytest.approx(100.0)
    for (lo_a, hi_a), (lo_b, _) in zip(blocks, blocks[1:]):
        assert lo_a <= hi_a and hi_a + truth.span <= lo_b + 1e-9  # a train episode ends before val starts
    assert truth.start_range() == (0.0, pytest.approx(97.0))
    with pytest.raises(ValueError, match="split must be one of"):
        truth.start_range("validation")


def test_zero_fraction_split_has_no_episodes():
    truth = DataTruth(linear_record(), GRID, dt=0.5, horizon=2.0, data_dt=0.5, splits=(0.8, 0.2, 0.0))
    assert truth.start_range("val")[1] >= truth.start_range("val")[0]
    with pytest.raises(ValueError, match="fraction 0"):
        truth.start_range("test")


@pytest.mark.parametrize(
    "data, match",
    [
        (np.full((5, 3, 3), np.nan), "contains NaN"),
        (np.array([[[1.0, np.inf]]]).repeat(5, 0), "contains NaN or inf"),
        (np.zeros((5, 3)), r"must have shape \(T, nx, ny\), got \(5, 3\)"),
        (np.zeros((5, 3, 3, 1)), r"must have shape \(T, nx, ny\)"),
        (np.zeros((5, 0, 3)), "empty axis"),
        (np.array(["a"] * 8).reshape(2, 2, 2), "real numbers"),
        (np.zeros((2, 2, 2), dtype=complex), "real numbers"),
    ],
)
def test_load_rejects_bad_arrays(data, match):
    with pytest.raises(ValueError, match=match):
        load_field_data(data)


def test_truth_rejects_short_records_and_bad_arguments():
    data = linear_record(frames=11)  # lasts 5 s
    with pytest.raises(ValueError, match="lasts 5 .*shorter than one horizon of 6"):
        DataTruth(data, GRID, dt=0.5, horizon=6.0, data_dt=0.5)
    with pytest.raises(ValueError, match="the val block .* shorter than one horizon of 2"):
        DataTruth(data, GRID, dt=0.5, horizon=2.0, data_dt=0.5)  # val lasts 1 s
    with pytest.raises(ValueError, match="data_dt is required"):
        DataTruth(data, GRID, dt=0.5, horizon=1.0)
    with pytest.raises(ValueError, match="splits"):
        DataTruth(data, GRID, dt=0.5, horizon=1.0, data_dt=0.5, splits=(0.5, 0.2, 0.2))
    for kw, match in [(dict(dt=0.0), "dt"), (dict(horizon=-1.0), "horizon"), (dict(variance=0.0), "variance"),
                      (dict(data_dt=float("nan")), "data_dt")]:
        args = dict(dt=0.5, horizon=1.0, data_dt=0.5) | kw
        with pytest.raises(ValueError, match=match):
            DataTruth(data, GRID, **args)
    with pytest.raises(ValueError, match="constant"):
        DataTruth(np.ones((11, 2, 2)), GRID, dt=0.5, horizon=1.0, data_dt=0.5)
    truth = DataTruth(data, GRID, dt=0.5, horizon=1.0, data_dt=0.5, splits=(1, 0, 0))
    with pytest.raises(ValueError, match="outside the record"):
        truth.at(np.array([5.5]))
    with pytest.raises(ValueError, match=r"t must have shape \(B,\)"):
        truth.at(1.0)


def test_bad_paths(tmp_path):
    with pytest.raises(ValueError, match="unknown data file suffix '.csv'"):
        load_field_data(tmp_path / "sst.csv")
    with pytest.raises(ValueError, match="not found"):
        load_field_data(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="not found"):
        DataTruth(str(tmp_path / "missing.nc"), GRID, dt=1.0, horizon=1.0)


def test_npz_round_trip_and_choice_of_array(tmp_path):
    data = linear_record().astype(np.float32)
    path = tmp_path / "rec.npz"
    np.savez(path, data=data, dt=0.5, units="degC", other=np.zeros((2, 2, 2)))
    got, meta = load_field_data(path)
    np.testing.assert_array_equal(got, data.astype(np.float64))
    assert got.dtype == np.float64 and meta == {"dt": 0.5, "units": "degC"}
    got, _ = load_field_data(path, key="other")
    assert got.shape == (2, 2, 2)
    with pytest.raises(ValueError, match="no array 'sst'"):
        load_field_data(path, key="sst")
    single = tmp_path / "single.npz"
    np.savez(single, sst=data)
    assert load_field_data(single)[0].shape == data.shape
    several = tmp_path / "several.npz"
    np.savez(several, a=data, b=data)
    with pytest.raises(ValueError, match="key="):
        load_field_data(several)
    truth = DataTruth(path, GRID, dt=0.1, horizon=2.0, normalise=False)  # dt taken from the file
    assert truth.data_dt == 0.5 and truth.units == "degC"
    with pytest.raises(ValueError, match="disagrees"):
        DataTruth(path, GRID, dt=0.1, horizon=2.0, data_dt=1.0)
    truth2 = DataTruth(load_field_data(path), GRID, dt=0.1, horizon=2.0, normalise=False)
    np.testing.assert_array_equal(truth2.at(np.array([3.3])), truth.at(np.array([3.3])))


def test_npz_object_arrays_are_not_loaded(tmp_path):
    path = tmp_path / "evil.npz"
    np.savez(path, data=np.array([{"a": 1}, None], dtype=object))
    with pytest.raises(ValueError, match="object arrays"):
        load_field_data(path)


def test_shipped_ocean_example_loads_and_regenerates(tmp_path):
    path = ocean_temperature_path()
    assert path.is_file() and path.stat().st_size < 1_000_000
    data, meta = load_field_data(path)
    assert data.shape == (400, 24, 24) and meta == {"dt": 1.0, "units": "degC"}
    assert 13.0 < data.mean() < 17.0 and 1.0 < data.std() < 3.0
    truth = DataTruth(path, Grid((32, 32)), dt=0.1, horizon=10.0)
    assert truth.at(np.array(truth.start_range("test"))).shape == (2, 32, 32)
    spec = importlib.util.spec_from_file_location("make_ocean_example", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["--out", str(tmp_path / "ocean.npz")])
    assert out.read_bytes() == path.read_bytes()


def test_netcdf_round_trip(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("netCDF4")
    data = linear_record()
    ds = xr.Dataset(
        {"sst": (("time", "y", "x"), data.transpose(0, 2, 1), {"units": "degC"})},
        coords={"time": np.arange(data.shape[0]) * 0.5},
    )
    path = tmp_path / "rec.nc"
    ds.to_netcdf(path)
    got, meta = load_field_data(path)
    np.testing.assert_allclose(got, data)  # reordered to (time, x, y)
    assert meta["units"] == "degC" and meta["dt"] == pytest.approx(0.5)
    truth = DataTruth(path, GRID, dt=0.1, horizon=2.0, normalise=False)
    from_array = DataTruth(data, GRID, 0.1, 2.0, 0.5, False)
    np.testing.assert_allclose(truth.at(np.array([1.25])), from_array.at(np.array([1.25])))
    two = tmp_path / "two.nc4"
    ds.assign(other=ds["sst"] * 2).to_netcdf(two)
    with pytest.raises(ValueError, match="key="):
        load_field_data(two)
    np.testing.assert_allclose(load_field_data(two, key="other")[0], 2 * data)


def test_netcdf_without_xarray_names_the_extra(tmp_path, monkeypatch):
    path = tmp_path / "rec.nc"
    path.write_bytes(b"")
    monkeypatch.setitem(sys.modules, "xarray", None)
    with pytest.raises(ImportError, match=r'pip install "clarity-gym\[netcdf\]"'):
        load_field_data(path)


def test_data_time_scale_is_linear_between_frames():
    data = np.zeros((3, 2, 2))
    data[1] = 1.0
    truth = DataTruth(data, GRID, dt=0.25, horizon=0.5, data_dt=2.0, normalise=False, splits=(1, 0, 0))
    np.testing.assert_allclose(truth.at(np.array([0.0, 0.5, 2.0, 3.0, 4.0]))[:, 0, 0], [0.0, 0.25, 1.0, 0.5, 0.0])
    assert math.isclose(truth.duration, 4.0)


def _npz_with_header(path: Path, shape, payload: bytes = b"\0" * 64) -> Path:
    """An ``.npz`` whose one array's ``.npy`` header claims ``shape`` but stores ``payload``."""
    import io
    import zipfile

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": tuple(shape)})
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data.npy", buf.getvalue() + payload)
    return path


def _broken_files(tmp_path: Path) -> dict:
    good = tmp_path / "good.npz"
    np.savez(good, data=np.ones((3, 4, 4)))
    files = {"empty": b"", "random": bytes(range(256)) * 4, "truncated": good.read_bytes()[:200],
             "text": b"time,x,y\n0,1,2\n", "npy": None, "pickled": None}
    out = {}
    for name, content in files.items():
        path = tmp_path / f"{name}.npz"
        if name == "npy":  # a bare .npy under an .npz name
            with path.open("wb") as f:
                np.save(f, np.ones((3, 4, 4)))
        elif name == "pickled":  # a pickle under an .npz name (numpy would suggest allow_pickle)
            import pickle

            path.write_bytes(pickle.dumps({"data": 1}))
        else:
            path.write_bytes(content)
        out[name] = path
    link = tmp_path / "link.npz"
    (tmp_path / "notes.txt").write_text("not data\n")
    link.symlink_to(tmp_path / "notes.txt")
    out["symlink_to_text"] = link
    out["huge_by_header"] = _npz_with_header(tmp_path / "huge.npz", (10**6, 10**6, 10**3))
    out["short_by_header"] = _npz_with_header(tmp_path / "short.npz", (10, 10, 10))
    return out


@pytest.mark.parametrize("kind", ["empty", "random", "truncated", "text", "npy", "pickled", "symlink_to_text",
                                  "huge_by_header", "short_by_header"])
def test_a_broken_data_file_is_named_and_nothing_suggests_pickle(tmp_path, kind):
    path = _broken_files(tmp_path)[kind]
    with pytest.raises(ValueError) as err:
        load_field_data(path)
    text = str(err.value)
    assert str(path) in text and "allow_pickle" not in text and "\n" not in text
    if kind == "huge_by_header":
        assert "limit" in text
    # the env front door gives the same one-line message
    import gymnasium as gym

    with pytest.raises(ValueError, match=str(path).replace(".", r"\.")):
        gym.make("ClarityCoverageDecay-v0", field="data", field_kwargs={"data": str(path)})


def test_a_header_is_read_before_the_array_is_allocated(tmp_path, monkeypatch):
    """The huge-by-header file is refused from its header: numpy's loader is never reached."""
    import clarity_gym.field.data as data

    def never(*a, **k):
        raise AssertionError("np.load was called")

    path = _npz_with_header(tmp_path / "huge.npz", (10**6, 10**6, 10**3))
    monkeypatch.setattr(data.np, "load", never)
    with pytest.raises(ValueError, match="more than the limit"):
        load_field_data(path)
