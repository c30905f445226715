"""``clarity-gym evaluate`` by task: each task's headline metrics (its config's ``METRICS``) in the table,
the CSV and the plot; each run's ``run.json``, the previous run's files removed; ``--no-progress`` hides
every bar."""

from __future__ import annotations

import csv
import json

import pytest

from clarity_gym.cli import main
from clarity_gym.commands.runs import RUN_FILE
from clarity_gym.envs.coverage.config import CoverageConfig
from clarity_gym.envs.landing.config import LandingConfig
from clarity_gym.envs.perceive.config import PerceiveConfig


def _run(capsys, out, *argv):
    rc = main(["evaluate", *argv, "--out", str(out), "--no-progress"])
    text = capsys.readouterr()
    assert rc == 0, text.err
    with open(out / "metrics.csv") as f:
        header = next(csv.reader(f))
    return text.out, header


@pytest.mark.parametrize(
    "env_id, argv, metrics",
    [
        ("ClarityLanding-v0", ["--policies", "landing-nominal", "--steps", "30"], ["landing_error", "min_h", "landed"]),
        ("ClarityPerceive-v0", ["--policies", "fly-and-stay", "--steps", "10"], ["q", "reached"]),
        ("ClarityFieldDecay-v0", ["--policies", "greedy", "--steps", "5"], ["rmse", "mean_error", "mean_deficit"]),
    ],
)
def test_each_task_reports_its_own_headline_metrics(tmp_path, capsys, env_id, argv, metrics):
    text, header = _run(capsys, tmp_path, "--env", env_id, "--seeds", "2", *argv)
    table = text.split("\n-")[0]
    for m in metrics:
        assert f"{m}_final" in table and f"{m}_avg" in table
    if env_id != "ClarityFieldDecay-v0":
        assert "mean_error" not in table
    assert header[3 : 3 + len(metrics)] == metrics  # the headline columns lead the CSV
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [f"{metrics[0]}.png"]


def test_the_tasks_declare_their_metrics():
    assert CoverageConfig.METRICS[0] == "rmse" and LandingConfig.METRICS == ("landing_error", "min_h", "landed")
    assert PerceiveConfig.METRICS == ("q", "reached")


def test_the_plot_follows_metrics(tmp_path, capsys):
    text, _ = _run(capsys, tmp_path, "--policies", "greedy", "--seeds", "1", "--steps", "3",
                   "--metrics", "mean_deficit", "--env-kwargs", "grid_shape=(10,10)")
    assert "mean_deficit_final" in text and "mean_error_final" not in text
    assert [p.name for p in tmp_path.glob("*.png")] == ["mean_deficit.png"]


def test_run_json_names_the_run_and_a_new_run_removes_the_previous_runs_files(tmp_path, capsys):
    _run(capsys, tmp_path, "--policies", "greedy", "--seeds", "2", "--seed-start", "3", "--steps", "3",
         "--env-kwargs", "grid_shape=(10,10)")
    record = json.loads((tmp_path / RUN_FILE).read_text())
    assert record["command"] == "evaluate" and record["env_id"] == "ClarityCoverage-v0"
    assert record["policies"] == ["greedy"] and record["seeds"] == {"first": 3, "last": 4, "count": 2}
    assert record["env_kwargs"] == {"grid_shape": (10, 10)} or record["env_kwargs"] == {"grid_shape": [10, 10]}
    assert record["versions"]["clarity-gym"] and record["status"] == "finished" and record["runs"] == 2
    assert record["files"] == ["metrics.csv", "mean_error.png"] and record["options"]["steps"] == 3
    (tmp_path / "notes.txt").write_text("mine")  # files no run recorded are left alone
    (tmp_path / "mine.png").write_bytes(b"mine")
    (tmp_path.parent / "outside.png").write_bytes(b"x")
    _run(capsys, tmp_path, "--env", "ClarityLanding-v0", "--policies", "landing-nominal", "--seeds", "1",
         "--steps", "5")
    assert not (tmp_path / "mean_error.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["landing_error.png", "metrics.csv", "mine.png", "notes.txt",
                                                          RUN_FILE]
    record = json.loads((tmp_path / RUN_FILE).read_text())
    assert record["env_id"] == "ClarityLanding-v0" and record["files"] == ["metrics.csv", "landing_error.png"]
    # a record naming files outside the folder or of other kinds removes nothing of them
    record["files"] = ["../outside.png", "notes.txt", "mine.png/..", "metrics.csv"]
    (tmp_path / RUN_FILE).write_text(json.dumps(record))
    _run(capsys, tmp_path, "--env", "ClarityLanding-v0", "--policies", "landing-nominal", "--seeds", "1",
         "--steps", "5")
    assert (tmp_path.parent / "outside.png").exists() and (tmp_path / "notes.txt").exists()


def test_a_run_that_fails_before_any_episode_leaves_the_folder_as_it_was(tmp_path, capsys):
    _run(capsys, tmp_path, "--policies", "greedy", "--seeds", "1", "--steps", "2", "--env-kwargs", "grid_shape=(10,10)")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert main(["evaluate", "--env-kwargs", "horizn=3", "--out", str(tmp_path), "--no-progress"]) == 2
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_no_progress_hides_the_hjb_solve_bar(tmp_path, capsys, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("CLARITY_GYM_CACHE", str(cache))  # a fresh cache: the policy solves
    assert main(["evaluate", "--env", "ClarityPerceive-v0", "--env-kwargs", "horizon=1", "--policies", "hjb",
                 "--seeds", "1", "--out", str(tmp_path / "ev"), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert any(cache.rglob("*")), "the solve should not have come from a cache"
    assert "HJB solve" not in err and "%|" not in err


def test_progress_bars_start_no_monitor_thread():
    """tqdm's monitor thread has an exit hook that joins it (a stopped command could hang at exit): our
    bars count and draw without it, shown or hidden."""
    import io
    import threading

    from clarity_gym._progress import progress_bar

    before = {t.ident for t in threading.enumerate()}
    sink = io.StringIO()
    with progress_bar(total=3, file=sink, mininterval=0) as bar:
        bar.update(3)
    assert bar.n == 3 and "3/3" in sink.getvalue()
    assert list(progress_bar(range(4), disable=True)) == [0, 1, 2, 3]
    assert {t.ident for t in threading.enumerate()} == before
