"""Imitation of a centralised team expert by the shared robot network (:mod:`clarity_gym.team_net`): behaviour
cloning, then DAgger (Ross, Gordon & Bagnell, AISTATS 2011).

Round 0 flies the expert on ``n_envs`` training episodes and records every robot's features with the
expert's action for it. Each later round ``r`` flies the network (the expert's action for a whole team with
probability ``beta0 * beta_decay^(r - 1)``), labels every visited state with the expert's action, adds them
to the data, and fits the network to all data so far: mean squared error on the action, or for a choosing
net (``choices``) cross-entropy on the candidate move nearest the expert's, plus ``regret_weight`` times the
expected regret of the net's choice distribution, ``sum_c softmax(z)_c (J_c - min J) / s``, where ``J_c`` are
the expert's own scores of the candidates (an expert exposing ``candidate_costs`` after ``act``, as
``team-rollout`` does) and ``s`` the data's mean spread ``max J - min J``: cost-sensitive classification,
which weighs a state by how much its choice matters. After each round the
network flies the validation seeds; the best round's network is ``model.safetensors``.

The expert is a ready policy object of the usual contract on the team ``dict`` observation (the command line
resolves it from a spec, e.g. ``team-rollout``). Everything written is whole at every moment: each round's
data (``data/round_R.npz``), network (``checkpoints/round_R.safetensors``) and ``dagger.json`` (settings,
every round's losses and validation score), and the optimiser's and generator's state after it
(``checkpoints/round_R.trainer.safetensors``); ``resume`` continues from the last finished round exactly as
the run would have gone on (a round without its trainer file restarts both). Ctrl-C and SIGTERM stop between
steps; the finished rounds stay.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._progress import bars_shown
from ._signals import held_signals, sigterm_as_ctrl_c

__all__ = ["DaggerSettings", "check_expert", "load_dagger_settings", "train_dagger", "TRAIN_SEED_START"]

#: First training episode seed (validation: ``val_seed_start``; the test split is seeds 0..199).
TRAIN_SEED_START = 1_000_000


@dataclass
class DaggerSettings:
    """Hyper-parameters of :func:`train_dagger` (``[dagger."ENV_ID"]`` of ``hyperparams.toml``)."""

    rounds: int = 8
    n_envs: int = 32  #: training episodes (teams) per round
    epochs: int = 4  #: passes over all data after each round
    batch_size: int = 512
    learning_rate: float = 1e-3
    beta0: float = 0.5  #: probability of the expert flying a team in round 1
    beta_decay: float = 0.5
    neighbours: int = 7
    width: int = 128
    token: int = 32
    val_seeds: int = 32
    val_seed_start: int = 1000
    expert: str = "team-rollout"  #: the expert's policy spec (resolved by the caller)
    base: str | None = None  #: a residual net's base team policy spec (resolved by the caller), or none
    choices: int = 0  #: with a base: choose among its move, ``choices - 2`` headings, hovering (0: regress)
    regret_weight: float = 0.0  #: a choosing net's weight on the expected regret under the expert's scores
    env_kwargs: dict = field(default_factory=dict)  #: env config overrides for training

    @classmethod
    def from_dict(cls, d: dict, where: str = "dagger") -> "DaggerSettings":
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ValueError(f"{where}: unknown key(s) {bad}; known: {sorted(names)}")
        s = cls(**d)
        ints = {"rounds": (1, 1000), "n_envs": (1, 4096), "epochs": (1, 1000), "batch_size": (1, 1 << 20),
                "neighbours": (1, 64), "width": (8, 1024), "token": (4, 256), "val_seeds": (1, 10_000),
                "val_seed_start": (0, 10**9)}
        for k, (lo, hi) in ints.items():
            v = getattr(s, k)
            if not (isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi):
                raise ValueError(f"{where} key {k!r} must be an integer in [{lo}, {hi}], got {v!r}")
        for k, lo_open in (("learning_rate", True), ("beta0", False), ("beta_decay", False)):
            v = getattr(s, k)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and (0 < v if lo_open else 0 <= v) and v <= 1):
                raise ValueError(f"{where} key {k!r} must be a number in {'(0' if lo_open else '[0'}, 1], got {v!r}")
        if not isinstance(s.expert, str) or not s.expert.strip():
            raise ValueError(f"{where} key 'expert' must be a policy spec, got {s.expert!r}")
        if not (isinstance(s.choices, int) and not isinstance(s.choices, bool) and (s.choices == 0 or 3 <= s.choices <= 34)):
            raise ValueError(f"{where} key 'choices' must be 0 or an integer in [3, 34], got {s.choices!r}")
        if s.choices and s.base is None:
            raise ValueError(f"{where} key 'choices' needs a base policy (key 'base')")
        if s.base is not None and (not isinstance(s.base, str) or not s.base.strip()):
            raise ValueError(f"{where} key 'base' must be a policy spec, got {s.base!r}")
        w = s.regret_weight
        if not (isinstance(w, (int, float)) and not isinstance(w, bool) and 0 <= w <= 1000):
            raise ValueError(f"{where} key 'regret_weight' must be a number in [0, 1000], got {w!r}")
        if w and not s.choices:
            raise ValueError(f"{where} key 'regret_weight' weighs a choosing net's choices: it needs 'choices'")
        if not isinstance(s.env_kwargs, dict):
            raise ValueError(f"{where} key 'env_kwargs' must be a table, got {s.env_kwargs!r}")
        return s


def load_dagger_settings(env_id: str, path=None, overrides: dict | None = None) -> DaggerSettings:
    """The ``[dagger."ENV_ID"]`` table of a hyper-parameter file (default the package's) over
    ``[dagger.default]``, then ``overrides``; every key checked."""
    from .policy_file import check_spec_from_file
    from .toml_spec import read_toml
    from .training import HYPERPARAMS_PATH

    p = Path(path) if path is not None else HYPERPARAMS_PATH
    table = read_toml(p, "hyper-parameter file").get("dagger", {})
    d = {**table.get("default", {}), **table.get(env_id, {})}
    for key in ("expert", "base"):  # a spec read from a file names no zip and grants no trust
        if d.get(key) is not None:
            d[key] = check_spec_from_file(d[key], f"{p.name} [dagger] key {key!r}")
    return DaggerSettings.from_dict({**d, **(overrides or {})}, f"[dagger.{env_id!r}]")


@dataclass
class DaggerResult:
    out: Path
    model_path: Path | None
    rounds_done: int
    best_round: int | None
    best_score: float
    history: list = field(default_factory=list)
    interrupted: bool = False
    stopped_by: str | None = None


def _flatten(features: dict, actions: np.ndarray) -> dict:
    return {**features, "action": np.clip(actions.reshape(-1, actions.shape[-1]), -1.0, 1.0).astype(np.float32)}


def train_dagger(env_id: str, expert, out, settings: DaggerSettings, *, env_kwargs: dict | None = None,
                 base=None, seed: int = 0, resume: bool = False, progress: bool = True, threads: int = 1,
                 expert_checked: bool = False) -> DaggerResult:
    """Train a :class:`~clarity_gym.team_net.TeamNet` by DAgger on ``expert`` (see the module docstring);
    with ``base`` (a team policy object; ``settings.base`` its spec) a residual net on it. torch runs on
    ``threads`` threads meanwhile (one is fastest for a net this small), restored after.
    ``expert_checked``: the caller has run :func:`check_expert` on these arguments (it is not run again)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        return _train_dagger(env_id, expert, out, settings, env_kwargs, base, seed, resume, progress, expert_checked)
    finally:
        torch.set_num_threads(before)


def _train_dagger(env_id, expert, out, settings, env_kwargs, base, seed, resume, progress, expert_checked) -> DaggerResult:
    import gymnasium as gym
    import torch
    from ._progress import progress_bar

    from .team_net import TeamFeatures, TeamNet, load_team_net, save_team_net

    env_kwargs = dict(env_kwargs or {})
    out = Path(out)
    probe = gym.make(env_id, **env_kwargs)
    config = probe.unwrapped.config
    probe.close()
    if not hasattr(config, "robot_config"):
        raise ValueError(f"DAgger trains a team policy: {env_id!r} is not a team env")
    if config.obs_type != "dict":
        raise ValueError(f"DAgger reads the team's dict observation: env_kwargs obs_type must be 'dict', got {config.obs_type!r}")
    feats = TeamFeatures(config, settings.neighbours)
    n_steps = config.n_steps
    record = out / "dagger.json"
    state = {"env_id": env_id, "env_kwargs": env_kwargs, "seed": seed, "settings": dataclasses.asdict(settings),
             "rounds": []}
    torch.manual_seed(seed)
    if (base is None) != (settings.base is None):
        raise ValueError("a residual team net needs both its base policy object and the spec settings.base")
    if not expert_checked:
        check_expert(env_id, expert, settings, env_kwargs)
    net = TeamNet(n_position=feats.n_position, width=settings.width, token=settings.token,
                  neighbours=settings.neighbours, residual=int(base is not None), choices=settings.choices)
    if resume and record.is_file():
        try:
            old = json.loads(record.read_text())
        except ValueError:
            raise ValueError(f"{record}: not a JSON record of a dagger run") from None
        if not isinstance(old, dict):
            raise ValueError(f"{record}: not a JSON record of a dagger run")
        same = {k: v for k, v in state["settings"].items() if k != "rounds"}
        old_settings = {**dataclasses.asdict(DaggerSettings()), **(old.get("settings") or {})}  # keys added since
        if old.get("env_id") != env_id or {k: v for k, v in old_settings.items() if k != "rounds"} != same:
            raise ValueError(f"{record}: a run of another env or settings; resume needs the same ones (rounds may grow)")
        rounds = old.get("rounds")
        if not (isinstance(rounds, list) and all(isinstance(x, dict) and x.get("round") == i
                                                  and isinstance(x.get("val_mean_deficit"), (int, float))
                                                  for i, x in enumerate(rounds))):
            raise ValueError(f"{record}: its 'rounds' are not the record of finished rounds 0, 1, ...")
        missing = [str(p) for r in range(len(rounds)) for p in (out / "data" / f"round_{r}.npz",
                                                                 out / "checkpoints" / f"round_{r}.safetensors")
                   if not p.is_file()]
        if missing:
            raise ValueError(f"{record}: resume needs every finished round's files, missing {missing[:2]}")
        state["rounds"] = rounds
        if state["rounds"]:
            net, _ = load_team_net(out / "checkpoints" / f"round_{len(state['rounds']) - 1}.safetensors")
            net.train()
    (out / "data").mkdir(parents=True, exist_ok=True)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    data = [_read_round(out / "data" / f"round_{r}.npz") for r in range(len(state["rounds"]))]
    opt = torch.optim.Adam(net.parameters(), lr=settings.learning_rate)
    rng = np.random.default_rng(seed)
    start = len(state["rounds"])
    if start and _trainer_path(out, start - 1).is_file():  # the optimiser and generator as the round left them
        _load_trainer(_trainer_path(out, start - 1), opt, rng)
    total = (settings.rounds - start) * n_steps * 2
    bar = progress_bar(total=total, unit="step", dynamic_ncols=True, disable=not bars_shown(progress), desc="dagger")
    interrupted, stopped_by = False, None
    train_env = gym.make_vec(env_id, num_envs=settings.n_envs, **env_kwargs)
    val_env = gym.make_vec(env_id, num_envs=settings.val_seeds, **env_kwargs)
    with sigterm_as_ctrl_c() as term:
        try:
            for r in range(start, settings.rounds):
                beta = 1.0 if r == 0 else settings.beta0 * settings.beta_decay ** (r - 1)
                seeds = [TRAIN_SEED_START + (seed * settings.rounds + r) * settings.n_envs + i for i in range(settings.n_envs)]
                t0 = time.process_time()
                rows = _collect(train_env, seeds, expert, base, net, feats, beta, rng, n_steps, bar.update,
                                settings.choices if settings.regret_weight else 0)
                data.append(rows)
                t1 = time.process_time()
                losses = _fit(net, opt, data, settings, rng)
                t2 = time.process_time()
                net.eval()
                score = _validate(val_env, net, base, feats, settings, n_steps, bar.update)
                net.train()
                t3 = time.process_time()
                with held_signals():
                    np.savez(out / "data" / f"round_{r}.npz", **rows)
                    save_team_net(net, out / "checkpoints" / f"round_{r}.safetensors", env_id=env_id, env_kwargs=env_kwargs,
                                  base=settings.base, extra={"round": r})
                    _save_trainer(_trainer_path(out, r), opt, rng)
                    best = min([x["val_mean_deficit"] for x in state["rounds"]], default=math.inf)
                    if score < best:
                        save_team_net(net, out / "model.safetensors", env_id=env_id, env_kwargs=env_kwargs,
                                      base=settings.base, extra={"round": r, "val_mean_deficit": score})
                    state["rounds"].append({"round": r, "beta": beta, "samples": int(sum(len(d["action"]) for d in data)),
                                            "loss_first": losses[0], "loss_last": losses[-1], "val_mean_deficit": score,
                                            "cpu_s": t3 - t0, "collect_cpu_s": t1 - t0, "fit_cpu_s": t2 - t1,
                                            "validate_cpu_s": t3 - t2})
                    _write_json(record, state)
                bar.set_postfix_str(f"round {r} val {score:.5f}")
        except KeyboardInterrupt:
            interrupted, stopped_by = True, term["got"] or "SIGINT"
    bar.close()
    train_env.close()
    val_env.close()
    rounds = state["rounds"]
    best_r = min(rounds, key=lambda x: x["val_mean_deficit"]) if rounds else None
    return DaggerResult(out, out / "model.safetensors" if rounds else None, len(rounds),
                        best_r["round"] if best_r else None, best_r["val_mean_deficit"] if best_r else math.inf,
                        rounds, interrupted, stopped_by)


def check_expert(env_id: str, expert, settings: DaggerSettings, env_kwargs: dict | None = None) -> None:
    """With ``settings.regret_weight``: that ``expert`` scores as many candidates as the net chooses among
    (``candidate_costs`` of shape ``(B, N, choices)`` after one ``act`` on a reset team of ``env_id``);
    ``ValueError`` otherwise. Nothing to check without."""
    if not settings.regret_weight:
        return
    if not hasattr(expert, "candidate_costs"):
        raise ValueError(f"regret_weight needs an expert that scores its candidates (candidate_costs), "
                         f"got a {type(expert).__name__}")
    import gymnasium as gym

    env = gym.make_vec(env_id, num_envs=1, **dict(env_kwargs or {}))
    obs, _ = env.reset(seed=0)
    a, _ = expert.act(obs, expert.initial_state(1))
    env.close()
    _expert_costs(expert, np.shape(a)[:2], settings.choices)


def _expert_costs(expert, teams_robots, choices: int) -> np.ndarray:
    """The expert's last ``candidate_costs`` as ``(B * N, choices)`` float32; ``ValueError`` for another shape."""
    c = np.asarray(expert.candidate_costs, dtype=np.float32)
    if c.shape != (*teams_robots, choices):
        raise ValueError(f"the expert scored candidates of shape {c.shape}; the net chooses among {choices} "
                         f"(give the expert choices - 2 headings)")
    return c.reshape(-1, choices)


def _collect(env, seeds, expert, base, net, feats, beta, rng, n_steps, tick, costs: int = 0) -> dict:
    """One round's episodes: every visited robot state's features and the expert's action for it (with
    ``costs``, also its ``costs`` of that many candidates)."""
    from .team_net import net_actions, net_inputs

    obs, _ = env.reset(seed=seeds)
    B = len(seeds)
    est = expert.initial_state(B)
    bst = base.initial_state(B) if base is not None else None
    parts = []
    for _ in range(n_steps):
        a_exp, est = expert.act(obs, est)
        a_exp = np.asarray(a_exp, dtype=np.float32)
        f, bst = net_inputs(feats, base, obs, bst)
        row = _flatten(f, a_exp)
        if costs:
            row["costs"] = _expert_costs(expert, a_exp.shape[:2], costs)
        parts.append(row)
        a = a_exp
        if beta < 1.0:  # the network flies the teams the expert does not
            a_net = net_actions(net, f).reshape(a_exp.shape)
            mine = rng.random(B) >= beta
            a = np.where(mine[:, None, None], a_net, a_exp)
        obs, *_ = env.step(a)
        tick(1)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _fit(net, opt, data, settings, rng) -> list[float]:
    """``epochs`` passes of minibatch MSE over all data; the mean loss of each epoch."""
    import torch

    from .team_net import INPUTS

    keys = [k for k in INPUTS if k in data[0]]
    allx = {k: torch.as_tensor(np.concatenate([d[k] for d in data])) for k in (*keys, "action")}
    n = len(allx["action"])
    if net.choices:
        from .team_net import candidate_moves

        cand = candidate_moves(allx["base"].numpy(), net.choices)
        labels = torch.as_tensor(((cand - allx["action"].numpy()[:, None]) ** 2).sum(-1).argmin(1))
    if settings.regret_weight:
        if not all("costs" in d for d in data):
            raise ValueError("regret_weight needs the expert's candidate costs in every round's data")
        c = np.concatenate([d["costs"] for d in data]).astype(np.float64)
        regret = c - c.min(1, keepdims=True)
        regret = torch.as_tensor(regret / max(float(regret.max(1).mean()), 1e-12), dtype=torch.float32)
    losses = []
    for _ in range(settings.epochs):
        perm = torch.as_tensor(rng.permutation(n))
        tot = 0.0
        for i in range(0, n, settings.batch_size):
            idx = perm[i:i + settings.batch_size]
            pred = net(*(allx[k][idx] for k in keys))  # a residual net's unclipped base + correction
            if net.choices:  # cross-entropy on the candidate nearest the expert's move
                loss = torch.nn.functional.cross_entropy(pred, labels[idx])
                if settings.regret_weight:
                    loss = loss + settings.regret_weight * (pred.softmax(1) * regret[idx]).sum(1).mean()
            else:
                loss = ((pred - allx["action"][idx]) ** 2).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += loss.item() * len(idx)
        losses.append(tot / n)
    return losses


def _validate(env, net, base, feats, settings, n_steps, tick) -> float:
    """The network's mean time-averaged ``mean_deficit`` over the validation seeds."""
    from .team_net import net_actions, net_inputs

    seeds = list(range(settings.val_seed_start, settings.val_seed_start + settings.val_seeds))
    obs, _ = env.reset(seed=seeds)
    bst = base.initial_state(len(seeds)) if base is not None else None
    total = 0.0
    for _ in range(n_steps):
        f, bst = net_inputs(feats, base, obs, bst)
        a = net_actions(net, f).reshape(len(seeds), feats.n_robots, -1)
        obs, _, _, _, info = env.step(a)
        total = total + np.asarray(info["mean_deficit"], dtype=np.float64)
        tick(1)
    return float(np.mean(total / n_steps))


_TRAINER = "clarity_gym.dagger_trainer"


def _trainer_path(out: Path, r: int) -> Path:
    return out / "checkpoints" / f"round_{r}.trainer.safetensors"


def _save_trainer(path: Path, opt, rng) -> None:
    """After a round: the Adam moments and step counts of every parameter (tensors) and the numpy
    generator's PCG64 state (four integers in the header), so that a resumed run continues exactly."""
    from safetensors.torch import save_file

    tensors = {}
    for i, p in enumerate(opt.param_groups[0]["params"]):
        st = opt.state.get(p)
        if st:
            tensors[f"step.{i}"] = st["step"].detach().cpu().reshape(1).clone()
            for key in ("exp_avg", "exp_avg_sq"):
                tensors[f"{key}.{i}"] = st[key].detach().cpu().clone().contiguous()
    g = rng.bit_generator.state
    header = {"version": 1, "rng": [g["state"]["state"], g["state"]["inc"], g["has_uint32"], g["uinteger"]]}
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata={_TRAINER: json.dumps(header)})
    tmp.replace(path)


def _load_trainer(path: Path, opt, rng) -> None:
    """Set ``opt`` and ``rng`` from :func:`_save_trainer`'s file; ``ValueError`` naming it unless every
    tensor fits its parameter and the generator state is four integers in PCG64's ranges."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    bad = f"{path}: not a dagger trainer state of this network"
    params = opt.param_groups[0]["params"]
    most = 2 * sum(p.numel() * p.element_size() for p in params) + 4096 * (len(params) + 1)  # moments, steps, header
    if path.stat().st_size > most:
        raise ValueError(f"{bad} (its {path.stat().st_size} bytes exceed the {most} its state can take)")
    try:
        with safe_open(str(path), framework="pt") as f:
            header = json.loads((f.metadata() or {})[_TRAINER])
        tensors = load_file(str(path))
    except Exception:  # noqa: BLE001 - any unreadable file is the same error
        raise ValueError(bad) from None
    g = header.get("rng") if isinstance(header, dict) and header.get("version") == 1 else None
    limits = (2**128, 2**128, 2, 2**32)
    if not (isinstance(g, list) and len(g) == 4 and all(type(v) is int and 0 <= v < hi for v, hi in zip(g, limits)) and g[1] % 2):
        raise ValueError(f"{bad} (its generator state)")
    state = {}
    for i, p in enumerate(params):
        got = [tensors.pop(f"{key}.{i}", None) for key in ("step", "exp_avg", "exp_avg_sq")]
        if all(t is None for t in got):
            continue
        step, m, v = got
        if step is None or m is None or v is None or step.shape != (1,) or m.shape != p.shape or v.shape != p.shape \
                or not all(t.dtype == p.dtype for t in (step, m, v)):
            raise ValueError(f"{bad} (parameter {i})")
        state[i] = {"step": step.reshape(()), "exp_avg": m, "exp_avg_sq": v}
    if tensors:
        raise ValueError(f"{bad} (unknown tensors {sorted(tensors)[:3]})")
    sd = opt.state_dict()
    sd["state"] = state
    opt.load_state_dict(sd)
    rng.bit_generator.state = {"bit_generator": "PCG64", "state": {"state": g[0], "inc": g[1]}, "has_uint32": g[2], "uinteger": g[3]}


def _read_round(path: Path) -> dict:
    """A round's data, its arrays' headers checked (sizes, no objects) before anything is loaded."""
    from .field.data import npz_headers

    npz_headers(path)
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))
    tmp.replace(path)
