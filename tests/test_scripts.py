"""The reproduction and benchmark scripts run and print the paper's numbers."""

import importlib.util
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load(name):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fig1_reproduces_the_paper(tmp_path, capsys):
    out = load("fig1_clarity_energy").main(["--out", str(tmp_path / "fig1.png")])
    assert (tmp_path / "fig1.png").stat().st_size > 10_000
    assert out["t_star"] == pytest.approx(57.4, abs=0.1)
    assert out["gain_10_20"] == pytest.approx(0.497, abs=5e-4)
    assert out["gain_160_320"] == pytest.approx(0.026, abs=5e-4)
    assert "T* (max clarity / energy)" in capsys.readouterr().out


def test_coverage_benchmark_runs(capsys):
    steps_per_s = load("bench_coverage").main(["--steps", "200", "--repeats", "1"])
    assert steps_per_s > 0
    assert "cell-updates/s" in capsys.readouterr().out


def test_demo_command_writes_a_frame(tmp_path, capsys):
    from clarity_gym.cli import main

    assert main(["demo", "--steps", "30", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "frame.png").exists()
    assert "mean_deficit" in capsys.readouterr().out
