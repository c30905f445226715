"""Write the shipped synthetic ocean-temperature record ``clarity_gym/data/ocean_temperature.npz``
(:func:`clarity_gym.field.data.ocean_temperature_path`), the same bytes on every run:

    python scripts/make_ocean_example.py [--out PATH]

A :class:`~clarity_gym.field.stgp.STGPTruth` on 24 x 24 cells of the unit square (Matérn-3/2, length
scale 0.2; time scale 40 s, 8 s inside a front around (0.7, 0.3)) sampled every second for 400 s from
a fixed seed, shown as ``15 + 2 m`` degC in float16; keys ``data`` ``(400, 24, 24)``, ``dt`` and ``units``.
"""

import argparse
import io
import zipfile
from pathlib import Path

import numpy as np

from clarity_gym.field.data import ocean_temperature_path
from clarity_gym.field.stgp import STGPTruth
from clarity_gym.grid import Grid

SEED = 20240917
SHAPE = (24, 24)
FRAMES = 400
DT = 1.0
MEAN, SPREAD = 15.0, 2.0


def time_scale_map(grid: Grid) -> np.ndarray:
    """40 s, falling smoothly to 8 s inside a disc of radius 0.2 around (0.7, 0.3)."""
    c = grid.centers()
    r = np.hypot(c[..., 0] - 0.7, c[..., 1] - 0.3)
    inside = 1.0 / (1.0 + np.exp((r - 0.2) / 0.04))
    return 40.0 + (8.0 - 40.0) * inside


def make_record() -> np.ndarray:
    """The record ``(FRAMES, 24, 24)`` in degC, float16."""
    grid = Grid(SHAPE)
    truth = STGPTruth(grid, DT, length_scale=0.2, nu=1.5, variance=1.0, time_scale=time_scale_map(grid))
    rng = np.random.default_rng(SEED)
    m = truth.initial(rng.standard_normal((1, truth.n_normals)))
    frames = [m[0]]
    for _ in range(FRAMES - 1):
        m = truth.advance(m, rng.standard_normal((1, truth.n_normals)))
        frames.append(m[0])
    return (MEAN + SPREAD * np.stack(frames)).astype(np.float16)


def write_npz(path: Path, arrays: dict) -> None:
    """An ``np.load``-able ``.npz`` with fixed member timestamps, so equal arrays give equal bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, value in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())


def main(argv=None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=ocean_temperature_path(),
                   help="the .npz to write (default: the package's)")
    a = p.parse_args(argv)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    data = make_record()
    write_npz(a.out, {"data": data, "dt": np.float64(DT), "units": np.str_("degC")})
    print(f"wrote {a.out}: data {data.shape} {data.dtype}, {a.out.stat().st_size / 1e3:.0f} kB")
    return a.out


if __name__ == "__main__":
    main()
