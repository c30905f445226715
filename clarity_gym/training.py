"""Stable-Baselines3 training on clarity_gym envs: hyper-parameters from ``hyperparams.toml`` (rl-zoo
style), the env's native vector env where it has one, a tqdm progress bar, CSV (and TensorBoard, when
installed) logs, periodic checkpoints, the SB3 model (to continue training) and a policy file of weights
and plain data only (``model.safetensors``, :func:`clarity_gym.sb3.save_policy`) that
``clarity-gym evaluate --policies ppo:PATH`` runs.

Both carry the env the model was trained on (``clarity_env_id``, ``clarity_env_kwargs``), so a loaded
policy can check that an evaluation env is the same task.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ._signals import sigterm_as_ctrl_c as _sigterm_as_ctrl_c
from .algos import ALGOS, algo_class, check_algo
from .toml_spec import read_toml

__all__ = ["ALGOS", "TrainResult", "export_for_acting", "load_hyperparams", "make_train_env", "train", "whole_units",
           "HYPERPARAMS_PATH"]

HYPERPARAMS_PATH = Path(__file__).with_name("hyperparams.toml")
#: Keys of a hyper-parameter table that are not keyword arguments of the SB3 algorithm.
_OWN_KEYS = frozenset({"n_envs", "env_kwargs", "normalize_reward", "policy", "residual", "residual_scale"})


def load_hyperparams(env_id: str, algo: str, path: Path | str | None = None) -> dict:
    """The ``[algo."env_id"]`` table of the TOML file (default :data:`HYPERPARAMS_PATH`), over
    ``[algo.default]``. An unknown ``algo`` raises ``ValueError``."""
    check_algo(algo)
    path = Path(path) if path is not None else HYPERPARAMS_PATH
    table = read_toml(path, "hyper-parameter file").get(algo, {})
    hp = copy.deepcopy(table.get("default", {}))
    specific = copy.deepcopy(table.get(env_id, {}))
    if "policy_kwargs" in specific and "policy_kwargs" in hp:
        specific["policy_kwargs"] = {**hp.pop("policy_kwargs"), **specific["policy_kwargs"]}
    hp.update(specific)
    return hp


def _schedule(key: str, text: str):
    """rl-zoo's ``"lin_X"``: a value decaying linearly from ``X`` to 0 over training."""
    if not text.startswith("lin_"):
        raise ValueError(f"hyper-parameter {key!r} must be a number or 'lin_<number>', got {text!r}")
    try:
        start = float(text[4:])
    except ValueError:
        raise ValueError(f"hyper-parameter {key!r} must be a number or 'lin_<number>', got {text!r}") from None
    return _Linear(start)


class _Linear:
    """``progress_remaining * start`` (SB3 calls schedules with the remaining progress, 1 -> 0)."""

    def __init__(self, start: float):
        self.start = start

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.start


def _has_native_vector(env_id: str) -> bool:
    import gymnasium as gym

    return gym.spec(env_id).vector_entry_point is not None


def make_train_env(env_id: str, n_envs: int, env_kwargs: dict, seed: int):
    """An SB3 ``VecEnv`` of ``n_envs`` copies (native vector env if registered, else ``DummyVecEnv``),
    wrapped in ``VecMonitor`` for episode statistics and seeded with ``seed``."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    import clarity_gym  # noqa: F401  (registers the ids)

    if _has_native_vector(env_id):
        from .sb3 import make_sb3_vec_env

        venv = make_sb3_vec_env(env_id, num_envs=n_envs, **env_kwargs)
    else:
        venv = DummyVecEnv([lambda: gym.make(env_id, **env_kwargs) for _ in range(n_envs)])
    venv.seed(seed)
    return VecMonitor(venv)


@dataclass
class TrainResult:
    model_path: Path
    out_dir: Path
    steps: int
    wall_s: float
    interrupted: bool
    episode_returns: list  #: mean episode return of each rollout (Monitor), in order
    model: Any = None  #: the trained SB3 model (as saved)
    policy_path: Path | None = None  #: the policy file (weights and plain data only)
    stopped_by: str | None = None  #: ``"SIGINT"`` (Ctrl-C) or ``"SIGTERM"`` when interrupted


def whole_units(steps: int, unit: int) -> int:
    """``steps`` rounded to the nearest multiple of ``unit`` (halves up), at least one ``unit``."""
    return max(1, math.floor(steps / unit + 0.5)) * unit


def _progress_callback(total: int, disable: bool):
    from stable_baselines3.common.callbacks import BaseCallback
    from ._progress import progress_bar

    class TqdmCallback(BaseCallback):
        """tqdm bar over env steps, showing the recent mean episode return."""

        def _on_training_start(self):
            self.bar = progress_bar(total=total, unit="step", dynamic_ncols=True, disable=disable)
            self.returns = []

        def _on_step(self):
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_rollout_end(self):
            buf = self.model.ep_info_buffer
            if buf:
                r = float(np.mean([e["r"] for e in buf]))
                self.returns.append(r)
                self.bar.set_postfix_str(f"ep_return {r:.4g}")

        def _on_training_end(self):
            self.bar.close()

    return TqdmCallback()


def train(
    env_id: str,
    algo: str = "ppo",
    steps: int = 100_000,
    seed: int = 0,
    out_dir: Path | str = "runs",
    hyperparams: dict | None = None,
    hyperparams_path: Path | str | None = None,
    env_kwargs: dict | None = None,
    checkpoint_every: int = 100_000,
    progress: bool = True,
    device: str = "cpu",
    threads: int | None = 1,
    log: Callable[[str], None] | None = None,
    shield: dict | None = None,
    callback=None,
    residual_base=None,
) -> TrainResult:
    """Train ``algo`` on ``env_id`` for ``steps`` env steps; write ``out_dir/model.zip`` (SB3's, to continue
    training), ``out_dir/model.safetensors`` (the policy file, :func:`clarity_gym.sb3.save_policy`),
    checkpoints under ``out_dir/checkpoints/`` every ``checkpoint_every`` env steps (0: none; else at least
    one vector step, ``n_envs``), logs (``progress.csv``; TensorBoard events when ``tensorboard`` is
    installed) and ``out_dir/train.json`` (the settings and timing).

    ``hyperparams`` override the file's table for this env id; ``env_kwargs`` are merged over its
    ``env_kwargs``; ``learning_rate``/``clip_range`` may be ``"lin_X"`` (linear decay from X to 0). PPO
    trains whole rollouts of ``n_steps * n_envs`` env steps and SAC whole collection rounds of
    ``train_freq * n_envs``, so ``steps`` is rounded to the nearest whole number of those (at least one);
    ``log`` (e.g. ``print``) gets that rounding as one line before training.

    Residual training: the hyper-parameter ``residual = SPEC`` (e.g. ``"landing-nominal"``) names the base
    policy that the policy file records, so ``ppo:PATH`` acts as ``clip(base + residual_scale * model)``
    (default scale 1); ``residual_base`` is that policy, acting during training
    (:func:`clarity_gym.residual.VecResidualAction`): a policy object with ``predict``, or a factory
    ``env -> policy`` called on one env of the task (on a team's robot rows, the team env with its
    ``dict`` observation, :func:`clarity_gym.residual.base_env_kwargs`), e.g.
    ``functools.partial(agents.make_policy, "landing-nominal")``. ``clarity-gym train`` makes it from the
    spec. On robot rows the base acts for the rows through :class:`clarity_gym.residual.TeamRowsBase`.

    ``shield`` (a dict of :class:`clarity_gym.envs.landing.cbf.ActionShield` options, ``{}`` for the
    defaults; ``ClarityLanding-v0``) filters every action through the clarity CBF-QP during training
    (:func:`clarity_gym.wrappers.VecLandingShield`), the composed residual action included. ``threads``
    sets ``torch.set_num_threads`` (1 is fastest for small MLPs on CPU). ``callback``: an SB3 callback run
    with the others (e.g. :mod:`clarity_gym.distributed`'s validation scores). Every argument is checked
    before anything is written. Ctrl-C or SIGTERM stops training cleanly and still saves the model and the
    policy file (``interrupted`` and ``stopped_by`` are set). The logs are closed on return (continue
    training from ``model.zip``).
    """
    run = _check_arguments(env_id, algo, steps, hyperparams, hyperparams_path, env_kwargs, checkpoint_every,
                           residual_base)
    if threads is not None:
        import torch

        torch.set_num_threads(int(threads))
    venv = _env_chain(run, seed, shield)
    out = Path(out_dir)
    model = _model(run, venv, seed, device, out)
    if log is not None:
        log(f"steps: {run.requested} asked -> {run.steps} trained ({run.steps // run.unit[0]} x {run.unit[1]}, "
            "rounded to the nearest, at least one)")
    bar = _progress_callback(run.steps, not progress)
    extra = [c for c in (_checkpoints(run, checkpoint_every, out), callback) if c is not None]
    learned = _learn_under_signals(model, run.steps, [bar, *extra], out)
    _write_record(out, run, model, seed, shield, learned)
    venv.close()
    model.logger.close()  # the CSV / TensorBoard writers: complete, and no file left open
    return TrainResult(learned.path, out, int(model.num_timesteps), learned.wall_s, learned.interrupted,
                       list(getattr(bar, "returns", [])), model, learned.policy_path, learned.stopped_by)


@dataclass
class _Run:
    """The checked settings of one training run."""

    env_id: str
    algo: str
    steps: int  #: env steps to train, whole units
    requested: int  #: env steps asked for
    unit: tuple[int, str]  #: the training unit, ``(env steps, description)``
    hp: dict  #: the algorithm's keyword arguments
    n_envs: int
    env_kwargs: dict
    normalize_reward: bool
    policy: Any  #: SB3 policy name, ``None``: chosen from the observation space
    residual: dict | None  #: ``{"policy": SPEC, "scale": s}``
    base: Any  #: the residual base policy


def _check_arguments(env_id, algo, steps, hyperparams, hyperparams_path, env_kwargs, checkpoint_every,
                     residual_base) -> _Run:
    """Every argument checked and the hyper-parameters resolved, before anything is built or written."""
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    hp = load_hyperparams(env_id, algo, hyperparams_path)
    hp.update(copy.deepcopy(hyperparams or {}))
    n_envs = hp.pop("n_envs", 1)
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"hyper-parameter 'n_envs' must be an integer >= 1, got {n_envs!r}")
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, (int, np.integer)) or (
        checkpoint_every != 0 and checkpoint_every < n_envs
    ):
        raise ValueError(f"checkpoint_every must be 0 (no checkpoints) or at least one vector step of the "
                         f"{n_envs} envs ({n_envs} env steps), got {checkpoint_every!r}")
    kw = {**hp.pop("env_kwargs", {}), **(env_kwargs or {})}
    normalize_reward = bool(hp.pop("normalize_reward", False))
    policy = hp.pop("policy", None)
    base, residual = _residual(env_id, kw, hp.pop("residual", None), hp.pop("residual_scale", None), residual_base)
    if algo == "ppo" and "batch_size" in hp:  # SB3 warns when a minibatch would be truncated
        hp["batch_size"] = min(int(hp["batch_size"]), int(hp.get("n_steps", 2048)) * n_envs)
    for key in ("learning_rate", "clip_range"):
        if isinstance(hp.get(key), str):
            hp[key] = _schedule(key, hp[key])
    rounded, unit = _round_steps(algo, int(steps), hp, n_envs)
    return _Run(env_id, algo, rounded, int(steps), unit, hp, n_envs, kw, normalize_reward, policy, residual, base)


def _env_chain(run: _Run, seed: int, shield: dict | None):
    """The training ``VecEnv``: the task's envs, the shield, the residual action outside it (the shield
    filters the composed action), reward normalisation last."""
    venv = make_train_env(run.env_id, run.n_envs, run.env_kwargs, seed)
    if shield is not None:
        from .wrappers import VecLandingShield

        venv = VecLandingShield(venv, **shield)
    if run.residual is not None:
        from .residual import TeamRowsBase, VecResidualAction

        base = TeamRowsBase(run.base, venv.unwrapped.venv) if run.env_kwargs.get("robot_rows") else run.base
        venv = VecResidualAction(venv, base, run.residual["scale"])
    if run.normalize_reward:
        from stable_baselines3.common.vec_env import VecNormalize

        venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=run.hp.get("gamma", 0.99))
    return venv


def _model(run: _Run, venv, seed: int, device: str, out: Path):
    """The SB3 model on ``venv``, logging to ``out`` and carrying the task it trains on."""
    import importlib.util

    from gymnasium import spaces
    from stable_baselines3.common.logger import configure

    if run.policy is None:
        run.policy = "MultiInputPolicy" if isinstance(venv.observation_space, spaces.Dict) else "MlpPolicy"
    model = algo_class(run.algo)(run.policy, venv, seed=seed, device=device, verbose=0, **run.hp)
    out.mkdir(parents=True, exist_ok=True)
    formats = ["csv"] + (["tensorboard"] if importlib.util.find_spec("tensorboard") else [])
    model.set_logger(configure(str(out), formats))
    model.clarity_env_id = run.env_id
    model.clarity_env_kwargs = run.env_kwargs
    model.clarity_residual = run.residual
    return model


def _checkpoints(run: _Run, every: int, out: Path):
    """SB3's checkpoint callback every ``every`` env steps, or ``None``."""
    if not every:
        return None
    from stable_baselines3.common.callbacks import CheckpointCallback

    return CheckpointCallback(every // run.n_envs, str(out / "checkpoints"), name_prefix=run.algo)


@dataclass
class _Learned:
    path: Path  #: the SB3 model
    policy_path: Path  #: the policy file
    wall_s: float
    interrupted: bool
    stopped_by: str | None


def _learn_under_signals(model, steps: int, callbacks: list, out: Path) -> _Learned:
    """``model.learn`` with Ctrl-C and SIGTERM as a clean stop, then the model and the policy file saved
    (a SIGTERM while saving waits for the files)."""
    from stable_baselines3.common.callbacks import CallbackList

    from .sb3 import save_policy

    bar = callbacks[0]
    t0 = time.perf_counter()
    interrupted, stopped_by = False, None
    with _sigterm_as_ctrl_c() as term:
        try:
            model.learn(total_timesteps=steps, callback=CallbackList(callbacks))
        except KeyboardInterrupt:
            interrupted = True
            stopped_by = term["got"] or "SIGINT"
            if hasattr(bar, "bar"):
                bar.bar.close()
        term["armed"] = False  # a SIGTERM from here on waits for the model to be saved
        wall = time.perf_counter() - t0
        path = out / "model.zip"
        model.save(path)
        policy_path = save_policy(model, out / "model.safetensors")
        if term["got"] and not interrupted:
            interrupted, stopped_by = True, term["got"]
    return _Learned(path, policy_path, wall, interrupted, stopped_by)


def _write_record(out: Path, run: _Run, model, seed: int, shield, learned: _Learned) -> None:
    """``out/train.json``: the settings and the timing."""
    info: dict[str, Any] = {
        "env_id": run.env_id,
        "algo": run.algo,
        "seed": seed,
        "steps": int(model.num_timesteps),
        "requested_steps": run.requested,
        "n_envs": run.n_envs,
        "env_kwargs": run.env_kwargs,
        "normalize_reward": run.normalize_reward,
        "shield": shield,
        "residual": run.residual,
        "policy": run.policy,
        "hyperparams": run.hp,
        "wall_s": learned.wall_s,
        "interrupted": learned.interrupted,
        "stopped_by": learned.stopped_by,
    }
    (out / "train.json").write_text(json.dumps(info, indent=2, default=str))


def _residual(env_id: str, env_kwargs: dict, spec, scale, base):
    """``(base policy, {"policy": spec, "scale": scale})`` for the ``residual`` hyper-parameters and
    ``residual_base``, or ``(None, None)``; a factory is called (so checked) on one env of the task.
    ``ValueError`` naming a bad value."""
    if spec is None:
        if scale is not None:
            raise ValueError(f"hyper-parameter 'residual_scale' ({scale!r}) needs 'residual', the base policy's spec")
        if base is not None:
            raise ValueError("residual_base needs the hyper-parameter 'residual', the base policy's spec that "
                             "the policy file records")
        return None, None
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"hyper-parameter 'residual' must be a policy spec such as 'landing-nominal', got {spec!r}")
    from .sb3 import check_residual
    from .residual import make_base

    record = check_residual({"policy": spec.strip(), "scale": 1.0 if scale is None else scale}, "hyper-parameter")
    if base is None:
        raise ValueError(f"hyper-parameter 'residual' = {spec!r} trains a correction to that policy: pass it as "
                         f"residual_base, a policy or a factory env -> policy such as "
                         f"functools.partial(agents.make_policy, {spec.strip()!r})")
    return make_base(base, env_id, env_kwargs), record


def _round_steps(algo: str, steps: int, hp: dict, n_envs: int) -> tuple[int, tuple[int, str]]:
    """``steps`` in whole training units (:func:`whole_units`) and the unit ``(env steps, description)``:
    PPO a rollout of ``n_steps`` per env, SAC a collection round of ``train_freq`` steps per env (one
    vector step where ``train_freq`` counts episodes)."""
    if algo == "ppo":
        n = int(hp.get("n_steps", 2048))
        unit = (n * n_envs, f"rollouts of {n_envs} envs x {n} steps")
    else:
        freq = hp.get("train_freq", 1)
        n = freq if isinstance(freq, int) else freq[0] if isinstance(freq, (tuple, list)) and list(freq[1:]) == ["step"] else 1
        unit = (int(n) * n_envs, f"rounds of {n_envs} envs x {n} steps")
    return whole_units(steps, unit[0]), unit


def export_for_acting(src, dst: Path | str, algo: str = "ppo", trust: bool = False) -> Path:
    """The policy file (:func:`clarity_gym.sb3.save_policy`) of a model: ``src`` is an SB3 model or the path
    of an SB3 zip, which is loaded only with ``trust=True`` (loading it runs the pickle inside). The file
    acts exactly like the model (same ``predict``, bit for bit); it holds no critic or optimizer, so it
    cannot continue training. Returns its path (suffix ``.safetensors``)."""
    from .sb3 import load_sb3_model, save_policy

    model = src if hasattr(src, "policy") else load_sb3_model(src, algo, trust=trust)
    return save_policy(model, dst)
