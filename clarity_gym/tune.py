"""Hyper-parameter searches with Ray Tune (``clarity-gym train --tune SPEC.toml``; docs/scale.md): the
search spec (:func:`load_tune_spec`, :func:`check_tune`) and the search (:func:`tune_search`), each trial a
:func:`clarity_gym.training.train` scored on validation seeds as it goes."""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

from .ray_backend import environ, require_ray
from .toml_spec import check_keys, check_values, one_of, read_toml, seed_range, spec_int

__all__ = ["TuneOutcome", "TuneSpec", "check_tune", "load_tune_spec", "tune_search"]

_KIND = "tune spec"
_TUNE_KEYS = {"steps", "samples", "report_every", "scheduler", "grace", "reduction_factor", "metric", "mode",
              "validation_seeds", "validation_seed_start", "validation_steps", "evaluation_seeds",
              "evaluation_seed_start", "search_seed", "address", "space"}


@dataclass
class TuneSpec:
    """A search (``clarity-gym train --tune SPEC.toml``; docs/scale.md): ``space`` maps hyper-parameters
    (keys of the env's table in ``hyperparams.toml``) to a list of values (a choice) or a range ``{low,
    high, log, integer}``; ``samples`` trials of ``steps`` env steps, each scored every ``report_every``
    steps on ``validation_seeds`` (the mean over them of ``metric``, a column of
    :func:`~clarity_gym.evaluation.sweep_table.episode_summary`), which must not meet the evaluation seeds."""

    space: dict
    steps: int | None = None
    samples: int = 8
    report_every: int | None = None
    scheduler: str = "asha"
    grace: int = 1
    reduction_factor: int = 2
    metric: str = "mean_deficit_avg"
    mode: str = "min"
    validation_seeds: list = field(default_factory=lambda: list(range(100_000, 100_016)))
    validation_steps: int | None = None
    evaluation_seeds: range = range(0, 1000)
    search_seed: int = 0
    address: str | None = None


def load_tune_spec(path, hyperparams: dict) -> TuneSpec:
    """Read and check a search spec against the hyper-parameter table ``hyperparams`` it searches;
    ``ValueError`` naming the file and the key otherwise."""
    d = read_toml(path, _KIND)
    where = repr(str(path))
    check_keys(_KIND, where, d, _TUNE_KEYS)
    space = d.get("space")
    if not isinstance(space, dict) or not space:
        raise ValueError(f"tune spec {where}: needs a [space] table of hyper-parameter = [values] or {{low, high}}")
    for key, v in space.items():
        if key not in hyperparams:
            raise ValueError(f"tune spec {where}: [space] {key!r} is not a key of the hyper-parameter table; "
                             f"keys: {sorted(hyperparams)}")
        check_values(_KIND, where, "[space]", key, v, "a non-empty list or a range")
    spec = TuneSpec(space)
    if "steps" in d:
        spec.steps = spec_int(_KIND, where, "steps", d["steps"], 1)
    spec.samples = spec_int(_KIND, where, "samples", d.get("samples", spec.samples), 1)
    if "report_every" in d:
        spec.report_every = spec_int(_KIND, where, "report_every", d["report_every"], 1)
    spec.scheduler = one_of(_KIND, where, "scheduler", d.get("scheduler", spec.scheduler), ("asha", "fifo"))
    spec.grace = spec_int(_KIND, where, "grace", d.get("grace", spec.grace), 1)
    spec.reduction_factor = spec_int(_KIND, where, "reduction_factor", d.get("reduction_factor", spec.reduction_factor), 2)
    spec.metric = d.get("metric", spec.metric)
    spec.mode = one_of(_KIND, where, "mode", d.get("mode", spec.mode), ("min", "max"))
    spec.validation_seeds = list(seed_range(_KIND, where, d, "validation_seeds", "validation_seed_start",
                                            len(spec.validation_seeds), spec.validation_seeds[0]))
    if "validation_steps" in d:
        spec.validation_steps = spec_int(_KIND, where, "validation_steps", d["validation_steps"], 1)
    ev = spec.evaluation_seeds = seed_range(_KIND, where, d, "evaluation_seeds", "evaluation_seed_start",
                                            len(spec.evaluation_seeds), 0)
    if ev.start < spec.validation_seeds[-1] + 1 and spec.validation_seeds[0] < ev.stop:
        raise ValueError(f"tune spec {where}: the validation seeds {spec.validation_seeds[0]}..{spec.validation_seeds[-1]} "
                         f"meet the evaluation seeds {ev.start}..{ev.stop - 1}; they must be disjoint")
    spec.search_seed = spec_int(_KIND, where, "search_seed", d.get("search_seed", 0), 0)
    spec.address = d.get("address")
    if spec.address is not None and not isinstance(spec.address, str):
        raise ValueError(f"tune spec {where}: 'address' must be 'auto' or host:port, got {spec.address!r}")
    return spec


def _search_space(space: dict) -> dict:
    from ray import tune

    out = {}
    for key, v in space.items():
        if isinstance(v, list):
            out[key] = tune.choice(v)
        elif v.get("integer"):
            lo, hi = int(v["low"]), int(v["high"]) + 1
            out[key] = tune.lograndint(lo, hi) if v.get("log") else tune.randint(lo, hi)
        else:
            out[key] = tune.loguniform(v["low"], v["high"]) if v.get("log") else tune.uniform(v["low"], v["high"])
    return out


def _validation_callback(job: dict):
    """An SB3 callback that scores the model on the validation seeds every ``job["every"]`` env steps and
    at the end, and reports each score to Tune with a checkpoint (the SB3 model and the policy file)."""
    import tempfile

    import numpy as np
    from ray import tune
    from stable_baselines3.common.callbacks import BaseCallback

    from .evaluation import evaluate
    from .evaluation.sweep_table import episode_summary
    from .policy_file import save_policy

    class Validate(BaseCallback):
        def _init_callback(self):
            self.next, self.last = job["every"], 0

        def _on_step(self):
            if self.num_timesteps >= self.next:
                self._report()
                while self.next <= self.num_timesteps:
                    self.next += job["every"]
            return True

        def _on_training_end(self):
            if self.last < self.num_timesteps:
                self._report()

        def _report(self):
            res = evaluate(job["env_id"], {"trial": self.model}, job["seeds"], self.model.clarity_env_kwargs,
                           job["max_steps"], progress=False, vector=True, chunk=len(job["seeds"]))
            score = float(np.mean([episode_summary(r)[job["metric"]] for r in res.runs]))
            self.last = self.num_timesteps
            with tempfile.TemporaryDirectory() as d:
                self.model.save(Path(d) / "model.zip")
                save_policy(self.model, Path(d) / "model.safetensors")
                tune.report({"score": score, "env_steps": int(self.num_timesteps)},
                            checkpoint=tune.Checkpoint.from_directory(d))

    return Validate()


def _tune_trial(config, job):
    """One trial: ``train`` with the searched hyper-parameters over the fixed ones, scored as it goes."""
    from ray import tune

    from .training import train

    kw = dict(job["train"])
    kw["hyperparams"] = {**kw.get("hyperparams", {}), **config}
    out = Path(tune.get_context().get_trial_dir()) / "train"
    train(job["env_id"], job["algo"], job["steps"], job["seed"], out, **kw, checkpoint_every=0, progress=False,
          callback=_validation_callback(job))


def _ctrl_c_stopper():
    """A Tune ``Stopper`` that stops every trial once its ``hit`` is set (by :func:`_ctrl_c_stops`)."""
    from ray import tune

    class CtrlC(tune.Stopper):
        hit = False

        def __call__(self, trial_id, result):
            return False

        def stop_all(self):
            return self.hit

    return CtrlC()


@contextlib.contextmanager
def _ctrl_c_stops(stopper):
    """While active (main thread): the first Ctrl-C sets ``stopper.hit`` (Tune stops the trials and
    returns what they reported), a second one raises ``KeyboardInterrupt``; Tune's own handler is off."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before, env = signal.getsignal(signal.SIGINT), os.environ.get("TUNE_DISABLE_SIGINT_HANDLER")

    def handler(signum, frame):
        stopper.hit = True
        print("stopping the trials (Ctrl-C again to abandon them)", file=sys.stderr)
        signal.signal(signal.SIGINT, signal.default_int_handler)

    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"
    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)
        if env is None:
            os.environ.pop("TUNE_DISABLE_SIGINT_HANDLER", None)
        else:
            os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = env


@dataclass
class TuneOutcome:
    table: Path  #: one row per trial, best first
    best_dir: Path | None  #: the best trial's model at its best score, and best.json
    best: dict | None
    trials: int
    interrupted: bool = False


def check_tune(path, env_id: str, algo: str, hyperparams: dict | None = None, hyperparams_path=None,
               env_kwargs: dict | None = None, **_) -> TuneSpec:
    """The search spec at ``path``, checked against the hyper-parameters it searches (the file's table
    for ``env_id`` and ``algo`` under ``hyperparams``) and its metric against what the env records;
    ``ValueError`` naming what is wrong. Needs Ray."""
    from .evaluation.sweep_table import summary_columns
    from .training import load_hyperparams

    require_ray("--tune")
    hp = {**load_hyperparams(env_id, algo, hyperparams_path), **(hyperparams or {})}
    spec = load_tune_spec(path, hp)
    columns = summary_columns(env_id, {**hp.get("env_kwargs", {}), **(env_kwargs or {})}, spec.validation_seeds[0])
    if spec.metric not in columns:
        raise ValueError(f"tune spec {str(path)!r}: metric {spec.metric!r} is not recorded; columns: {columns}")
    return spec


def tune_search(env_id: str, algo: str, spec: TuneSpec, out, seed: int = 0, steps: int | None = None,
                train_kwargs: dict | None = None, progress: bool = True) -> TuneOutcome:
    """Search ``spec.space`` with Ray Tune (random draws, seeded by ``spec.search_seed``; ASHA stops
    trials that score worst at a rung of ``spec.grace`` x ``spec.reduction_factor``^k reports), each trial
    one CPU, training ``spec.steps`` (else ``steps``) env steps with :func:`clarity_gym.training.train`
    (training seed ``seed``; ``train_kwargs``: its ``hyperparams``, the fixed overrides, and
    ``hyperparams_path``, ``env_kwargs``, ``shield``). Writes ``out/search.csv`` (a row per trial: the
    searched values, the last and best score, env steps, reports) and ``out/best/`` (``model.safetensors``,
    ``model.zip`` and ``best.json``: the best trial's full hyper-parameters and overrides, its model at its
    best validation score); Tune's own records go under ``out/tune``. Needs a Ray connection
    (:func:`connect`)."""
    import csv
    import json
    import shutil

    from ray import tune
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler
    from ray.tune.search import BasicVariantGenerator

    from .training import load_hyperparams

    out = Path(out).resolve()
    steps = spec.steps or steps
    every = spec.report_every or max(1, steps // 4)
    kw = dict(train_kwargs or {})
    if kw.get("hyperparams_path") is not None:  # trials run in their own folders
        kw["hyperparams_path"] = str(Path(kw["hyperparams_path"]).resolve())
    job = dict(env_id=env_id, algo=algo, steps=steps, seed=seed, train=kw, every=every, seeds=spec.validation_seeds,
               max_steps=spec.validation_steps, metric=spec.metric)
    reports = -(-steps // every)
    scheduler = (ASHAScheduler(time_attr="training_iteration", max_t=reports + 1,  # + 1: steps round up to rollouts
                               grace_period=min(spec.grace, reports),
                               reduction_factor=spec.reduction_factor)
                 if spec.scheduler == "asha" else FIFOScheduler())
    stopper = _ctrl_c_stopper()
    trainable = tune.with_resources(tune.with_parameters(_tune_trial, job=job), {"cpu": 1})
    tuner = tune.Tuner(
        trainable,
        param_space=_search_space(spec.space),
        tune_config=tune.TuneConfig(metric="score", mode=spec.mode, scheduler=scheduler, num_samples=spec.samples,
                                    search_alg=BasicVariantGenerator(random_state=spec.search_seed)),
        run_config=tune.RunConfig(name="tune", storage_path=str(out), verbose=1 if progress else 0, stop=stopper,
                                  checkpoint_config=tune.CheckpointConfig(num_to_keep=1, checkpoint_score_attribute="score",
                                                                          checkpoint_score_order=spec.mode)),
    )
    quiet = {"TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S": "0"}  # every report is a checkpoint
    with _ctrl_c_stops(stopper), environ(**quiet):
        try:
            grid = tuner.fit()
        except KeyboardInterrupt:  # a second Ctrl-C
            grid = tuner.get_results()
    interrupted = stopper.hit
    rows, best = [], None
    sign = 1 if spec.mode == "min" else -1
    for r in grid:
        df = r.metrics_dataframe
        scores = [] if df is None or "score" not in df else [float(x) for x in df["score"]]
        row = {"trial": (r.metrics or {}).get("trial_id", r.path.rsplit("/", 1)[-1] if r.path else ""),
               **{k: r.config.get(k) for k in spec.space},
               "score_last": scores[-1] if scores else None,
               "score_best": (min if spec.mode == "min" else max)(scores) if scores else None,
               "env_steps": (r.metrics or {}).get("env_steps"), "reports": len(scores),
               "stopped_early": bool(scores) and len(scores) < reports, "error": repr(r.error) if r.error else ""}
        rows.append(row)
        if scores and r.best_checkpoints and (best is None or sign * row["score_best"] < sign * best[0]["score_best"]):
            ckpt, metrics = min(r.best_checkpoints, key=lambda cm: sign * cm[1]["score"])
            best = (row, r.config, ckpt, metrics)
    rows.sort(key=lambda row: (row["score_best"] is None, sign * (row["score_best"] or 0)))
    out.mkdir(parents=True, exist_ok=True)
    table = out / "search.csv"
    with table.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["trial"])
        w.writeheader()
        w.writerows(rows)
    best_dir = info = None
    if best is not None:
        row, config, ckpt, metrics = best
        best_dir = out / "best"
        if best_dir.exists():
            shutil.rmtree(best_dir)
        with ckpt.as_directory() as d:
            shutil.copytree(d, best_dir)
        info = {"env_id": env_id, "algo": algo, "seed": seed, "trial": row["trial"], "metric": spec.metric,
                "mode": spec.mode, "score": metrics["score"], "env_steps": metrics.get("env_steps"),
                "searched": {k: config.get(k) for k in spec.space},
                "overrides": {**kw.get("hyperparams", {}), **config}, "env_kwargs": kw.get("env_kwargs", {}),
                "hyperparams": {**load_hyperparams(env_id, algo, kw.get("hyperparams_path")),
                                **kw.get("hyperparams", {}), **config},
                "validation_seeds": [spec.validation_seeds[0], spec.validation_seeds[-1]],
                "evaluation_seeds": [spec.evaluation_seeds.start, spec.evaluation_seeds.stop - 1]}
        (best_dir / "best.json").write_text(json.dumps(info, indent=2, default=str))
    return TuneOutcome(table, best_dir, info, len(rows), interrupted)
