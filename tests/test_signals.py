"""Ctrl-C and SIGTERM stop ``clarity-gym evaluate`` and ``clarity-gym sweep`` as ``train`` stops: the
finished runs are kept whole, the table and plots are written from them, and the exit status says which
signal (130 or 143) in one line."""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from _stopping import child_env, signal_and_wait

ROOT = Path(__file__).resolve().parents[1]
#: The command line with Python's own Ctrl-C handler (a child of a shell that ignores SIGINT inherits that).
@pytest.fixture(autouse=True)
def _ctrl_c_raises():
    """Ctrl-C raises KeyboardInterrupt in this test, whatever handler an earlier test in this worker left."""
    before = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


RUN = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
       "from clarity_gym.cli import main; sys.exit(main(sys.argv[1:]))")
STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}
SAYS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated (SIGTERM)"}


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def _stop_after(argv, path: Path, lines: int, sig) -> tuple[int, str, str]:
    """Run the command line, send ``sig`` once ``path`` has ``lines`` lines; its status, stdout, stderr."""
    proc = subprocess.Popen([sys.executable, "-c", RUN, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=child_env(), cwd=ROOT)
    try:
        deadline = time.monotonic() + 180
        while _lines(path) < lines:  # at least one run is finished
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, f"{path} did not reach {lines} lines within 180 s"
            time.sleep(0.1)
        stdout, stderr = signal_and_wait(proc, sig)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, stdout, stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stopped_evaluation_keeps_whole_runs_and_reports_them(tmp_path, sig):
    out, steps = tmp_path / "ev", 20
    argv = ["evaluate", "--policies", "greedy,ergodic-uniform", "--seeds", "20000", "--steps", str(steps),
            "--env-kwargs", "start=random", "--out", str(out), "--no-progress"]
    rc, stdout, stderr = _stop_after(argv, out / "metrics.csv", 1 + 2 * (steps + 1), sig)
    err = [line for line in stderr.splitlines() if line.strip()]
    assert rc == STATUS[sig] and len(err) == 1 and err[0].startswith(SAYS[sig]), stderr
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    runs = Counter((r["policy"], r["seed"]) for r in rows)
    assert runs and set(runs.values()) == {steps + 1}, runs  # every run whole
    assert [int(r["step"]) for r in rows] == list(range(steps + 1)) * len(runs)
    assert f"cover the {len(runs)} finished runs" in err[0]
    table = {line.split()[0]: int(line.split()[1]) for line in stdout.splitlines()
             if line.split()[:1] in (["greedy"], ["ergodic-uniform"])}
    assert sum(table.values()) == len(runs) and table == dict(Counter(p for p, _ in runs))
    assert (out / "mean_error.png").stat().st_size > 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stopped_sweep_keeps_its_rows_and_refreshes_the_parquet(tmp_path, sig):
    spec, out = tmp_path / "s.toml", tmp_path / "sw"
    spec.write_text('env = "ClarityCoverageDecay-v0"\nseeds = 20000\nsteps = 5\nchunk = 1\npolicies = ["greedy"]\n'
                    "[sweep]\nR = [0.02, 0.05]\n")
    rc, stdout, stderr = _stop_after(["sweep", str(spec), "--out", str(out), "--no-progress"], out / "sweep.csv", 3,
                                     sig)
    err = [line for line in stderr.splitlines() if line.strip()]
    assert rc == STATUS[sig] and len(err) == 1 and err[0].startswith(SAYS[sig]), stderr
    assert stdout.startswith("sweep s.toml: 2 cells x 20000 seeds = 40000 runs")
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(r["steps"] == "5" and r["mean_error_avg"] for r in rows)
    assert f"ran {len(rows)}, skipped 0" in stdout
    assert (out / "mean_error_avg_by_R.png").stat().st_size > 0
    pq = pytest.importorskip("pyarrow.parquet")
    assert pq.read_table(out / "sweep.parquet").num_rows == len(rows)


class _Stopping(float):
    """A metric value that sends ``sig`` to this process the first time it is read or written (a signal in
    the middle of a write)."""

    sig, armed = signal.SIGINT, False

    def __float__(self):
        self._fire()
        return 0.0

    def __repr__(self):
        self._fire()
        return "0.0"

    __str__ = __repr__

    def _fire(self):
        if type(self).armed:
            type(self).armed = False
            signal.raise_signal(self.sig)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_mid_run_leaves_no_part_of_it_in_the_csv(tmp_path, sig, monkeypatch):
    from clarity_gym._signals import sigterm_as_ctrl_c
    from clarity_gym.evaluation import CsvWriter, RunRecord

    monkeypatch.setattr(_Stopping, "sig", sig)
    monkeypatch.setattr(_Stopping, "armed", True)
    whole = RunRecord("a", 0, {"m": np.arange(4.0)}, 3, False, 0.0)
    torn = RunRecord("a", 1, {"m": np.array([0.0, 1.0, _Stopping(2.0), 3.0], dtype=object)}, 3, False, 0.0)
    path = tmp_path / "metrics.csv"
    with sigterm_as_ctrl_c(replace=True), pytest.raises(KeyboardInterrupt):
        with CsvWriter(path) as w:
            w.add(whole)
            w.add(torn)
    assert w.runs == 1
    assert path.read_text().splitlines() == ["policy,seed,step,m", *(f"a,0,{i},{i:.1f}" for i in range(4))]


def test_a_signal_mid_chunk_leaves_the_sweep_table_and_its_file_alike(tmp_path, monkeypatch):
    from clarity_gym.evaluation.sweep import SweepTable

    monkeypatch.setattr(_Stopping, "armed", True)

    path = tmp_path / "sweep.csv"
    table = SweepTable(path)
    table.add([{"cell": "c", "seed": 0, "x": 1.0}])
    with pytest.raises(KeyboardInterrupt):
        table.add([{"cell": "c", "seed": s, "x": _Stopping(1.0) if s == 2 else "w"} for s in (1, 2, 3)])
    assert len(table.rows) == 1 and table.done == {("c", 0)}
    assert [r["seed"] for r in SweepTable(path).rows] == [0]


def test_held_signals_delivers_a_signal_after_the_write():
    from clarity_gym._signals import held_signals, sigterm_as_ctrl_c

    done = []
    with sigterm_as_ctrl_c(replace=True) as term, pytest.raises(KeyboardInterrupt):
        with held_signals():
            signal.raise_signal(signal.SIGTERM)
            done.append("written")
    assert done == ["written"] and term["got"] == "SIGTERM"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stopped_hjb_solve_exits_in_one_line_and_leaves_no_partial_file(tmp_path, sig):
    """``perceive`` stops during its solve: the status and line of the signal, no traceback, nothing cached."""
    argv = ["perceive", "--grid", "161x161", "--q-points", "51", "--cache-dir", str(tmp_path / "cache"),
            "--out", str(tmp_path / "out")]
    proc = subprocess.Popen([sys.executable, "-c", RUN, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=child_env(), cwd=ROOT)
    try:
        time.sleep(6)  # imports, the env and the solve's set-up; the solve itself takes far longer
        assert proc.poll() is None, proc.communicate()
        stdout, stderr = signal_and_wait(proc, sig)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == STATUS[sig], stderr
    assert stderr.strip().splitlines()[-1] == SAYS[sig] and "Traceback" not in stderr
    assert not list((tmp_path / "cache").rglob("*.pt")) and not list((tmp_path / "cache").rglob("*.tmp"))
