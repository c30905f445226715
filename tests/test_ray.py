"""The Ray backend (clarity_gym.distributed) on one local Ray instance of 2 CPUs: ``evaluate --ray`` and
``sweep --ray`` equal the local runs bit for bit; a worker killed mid-task has its task retried, every
seed coming back exactly once."""

from __future__ import annotations

import os
import signal
import sys

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from agents import make_policy, policy_factories  # noqa: E402
from clarity_gym.cli import main  # noqa: E402
from clarity_gym.distributed import RayExecutor, connect  # noqa: E402
from clarity_gym.evaluation import evaluate, plan_chunks, run_chunk  # noqa: E402

ENV = "ClarityCoverageDecay-v0"
SMALL = {"grid_shape": (16, 16)}


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance of 2 CPUs for the module (start-up is the slow part). Its workers' output is
    not forwarded here: a worker ending late would print into a later test's captured stderr, which the
    tests read as a command's own."""
    with connect(num_cpus=2, log_to_driver=False):
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers get this module's classes
        yield ray
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def _same_runs(a, b):
    assert [(r.policy, r.seed, r.steps) for r in a.runs] == [(r.policy, r.seed, r.steps) for r in b.runs]
    for x, y in zip(a.runs, b.runs):
        assert x.metrics.keys() == y.metrics.keys()
        for k in x.metrics:
            np.testing.assert_array_equal(x.metrics[k], y.metrics[k], err_msg=f"{x.policy} seed {x.seed} {k}")


def test_ray_evaluate_equals_local_evaluate(local_ray, tmp_path, capsys):
    common = ["evaluate", "--env", ENV, "--policies", "greedy,ergodic-clarity", "--seeds", "5", "--seed-start", "3",
              "--steps", "12", "--chunk", "2", "--env-kwargs", "grid_shape=(16,16)", "--no-progress"]
    assert main([*common, "--vector", "--out", str(tmp_path / "local")]) == 0
    local = capsys.readouterr().out
    assert main([*common, "--ray", "--out", str(tmp_path / "ray")]) == 0
    on_ray = capsys.readouterr().out
    # the CSV: the same bytes (rows put back in policy and seed order); the table: the same but wall_s
    assert (tmp_path / "ray" / "metrics.csv").read_bytes() == (tmp_path / "local" / "metrics.csv").read_bytes()
    table = [line.rsplit(maxsplit=1)[0] for line in local.splitlines() if line.startswith(("greedy", "ergodic"))]
    assert len(table) == 2
    assert table == [line.rsplit(maxsplit=1)[0] for line in on_ray.splitlines() if line.startswith(("greedy", "ergodic"))]
    # the API: the same runs for any chunking on Ray, the PPO policy file included
    specs = ["greedy", "ppo:agents/models/ppo_coverage_decay.safetensors"]
    a = evaluate(ENV, policy_factories(specs), range(4), max_steps=8, progress=False, vector=True, chunk=4)
    b = evaluate(ENV, policy_factories(specs), range(4), max_steps=8, progress=False, chunk=3, executor=RayExecutor())
    _same_runs(a, b)


class KillOnce:
    """Greedy, but the first process to reach step 5 of a chunk kills itself (SIGKILL, as an OOM kill
    or a lost node would), leaving a marker; the retried task finds the marker and runs through."""

    def __init__(self, env, marker):
        self.inner, self.marker, self.calls = make_policy("greedy", env), marker, 0

    def reset(self):
        self.inner.reset()

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        if self.calls == 5:
            try:
                os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                pass
            else:
                os.kill(os.getpid(), signal.SIGKILL)
        return self.inner.predict(obs, state, episode_start, deterministic)


class KillOnceFactory:
    def __init__(self, marker):
        self.marker = marker

    def __call__(self, env):
        return KillOnce(env, self.marker)


def test_a_killed_worker_loses_no_seed_and_counts_none_twice(local_ray, tmp_path):
    marker = str(tmp_path / "killed")
    seeds = list(range(6))
    chunks = plan_chunks({"greedy": KillOnceFactory(marker)}, ENV, seeds, 1, SMALL, max_steps=10)
    results = list(RayExecutor()(chunks))
    assert os.path.exists(marker)  # a worker did die mid-task
    assert sorted(r.index for r in results) == list(range(len(chunks)))
    records = sorted((rec for r in results for rec in r.records), key=lambda rec: rec.seed)
    assert [rec.seed for rec in records] == seeds
    local = [run_chunk(c).records[0] for c in plan_chunks(policy_factories(["greedy"]), ENV, seeds, 1, SMALL, 10)]
    for x, y in zip(records, local):
        for k in x.metrics:
            np.testing.assert_array_equal(x.metrics[k], y.metrics[k])


def test_ray_sweep_equals_the_local_one(local_ray, tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('env = "ClarityCoverageDecay-v0"\nseeds = 3\nsteps = 6\nchunk = 2\n[config]\ngrid_shape = [16, 16]\n'
                    '[sweep]\nR = [0.02, 0.05]\n[policies]\ngreedy = {}\n"ergodic-clarity" = { modes = [3, 5] }\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "local"), "--no-progress"]) == 0
    assert main(["sweep", str(spec), "--out", str(tmp_path / "ray"), "--ray", "--no-progress"]) == 0
    assert "ran 18, skipped 0" in capsys.readouterr().out

    def rows(path):
        import csv

        with open(path) as f:
            return sorted((r["cell"], r["seed"], r["mean_error_avg"], r["return"]) for r in csv.DictReader(f))

    assert rows(tmp_path / "ray" / "sweep.csv") == rows(tmp_path / "local" / "sweep.csv")


TUNE = """
steps = 512
samples = 2
report_every = 256
validation_seeds = 2
validation_steps = 10
[space]
learning_rate = { low = 1e-4, high = 1e-3, log = true }
gamma = [0.95, 0.98]
"""
TINY = ["n_envs=2", "n_steps=128", "batch_size=128", "n_epochs=1", "policy_kwargs={'net_arch': [16]}"]


def test_a_tiny_tune_search_writes_its_table_and_best_model(local_ray, tmp_path, capsys):
    import csv
    import json

    import gymnasium as gym

    spec, out = tmp_path / "t.toml", tmp_path / "tune"
    spec.write_text(TUNE)
    assert main(["train", "--env", ENV, "--tune", str(spec), "--set", *TINY, "--out", str(out), "--no-progress"]) == 0
    assert "searched 2 trials" in capsys.readouterr().out
    with open(out / "search.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(r["score_best"] for r in rows)
    assert {r["gamma"] for r in rows} <= {"0.95", "0.98"} and all(1e-4 <= float(r["learning_rate"]) <= 1e-3 for r in rows)
    best = json.loads((out / "best" / "best.json").read_text())
    assert best["score"] == pytest.approx(min(float(r["score_best"]) for r in rows))
    assert best["hyperparams"]["n_envs"] == 2 and best["hyperparams"]["gae_lambda"] == 0.95  # the file's, under --set
    assert best["validation_seeds"][0] > best["evaluation_seeds"][1]
    policy = make_policy(f"ppo:{out / 'best' / 'model.safetensors'}", gym.make(ENV))
    assert policy.predict(gym.make(ENV).reset(seed=0)[0])[0].shape == (2,)


@pytest.mark.parametrize("line, named", [
    ("[space]\nlearning_rte = [1e-4]\n", "learning_rte"),
    ("validation_seed_start = 10\n[space]\ngamma = [0.9]\n", "disjoint"),
    ("metric = 'nosuch'\n[space]\ngamma = [0.9]\n", "nosuch"),
    ("[space]\ngamma = { low = 1, high = 0 }\n", "low < high"),
])
def test_bad_tune_specs_fail_in_one_line(tmp_path, capsys, line, named):
    spec = tmp_path / "t.toml"
    spec.write_text(line)
    assert main(["train", "--env", ENV, "--tune", str(spec), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(err) == 1 and err[0].startswith("error: ") and named in err[0], err
