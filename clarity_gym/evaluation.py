"""Headless evaluation: run registered policies on the same fixed seeds of an env id, record per-step
metrics, summarise them with 95% confidence intervals over seeds, write a CSV and a PNG.

The metrics are the numeric entries of the env's ``info`` (the coverage env: ``mean_error`` =
mean(q - q_T), the paper's Fig. 2d, ``mean_deficit``, ``fraction_at_target``) plus the running ``return``.
After an episode ends (terminated or truncated before the longest one) its last values are held, so
every run has the same number of steps.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "EvaluationResult",
    "RunRecord",
    "evaluate",
    "mean_ci",
    "parse_env_kwargs",
    "split_policy_specs",
    "student_t_975",
    "summary_rows",
    "format_table",
    "write_csv",
    "plot_metric",
    "seed_independent_policies",
    "paired_differences",
    "seed_averages",
]

#: Summary metrics, in table order, when the env's info has them.
SUMMARY_METRICS = ("mean_error", "mean_deficit")


# --------------------------------------------------------------------------------------- helpers
def split_policy_specs(text: str) -> list[str]:
    """``"greedy,ergodic-clarity:modes=10,refresh=5,ppo:m.zip"`` -> specs. A comma-separated piece with an
    ``=`` before any ``:`` is an option of the previous spec (``refresh=5`` above), not a new policy."""
    specs: list[str] = []
    for piece in (p.strip() for p in text.split(",")):
        if not piece:
            continue
        head = piece.split(":", 1)[0]
        if "=" in head and specs:
            specs[-1] += "," + piece
        else:
            specs.append(piece)
    if not specs:
        raise ValueError(f"no policy specs in {text!r}")
    return specs


def parse_env_kwargs(items) -> dict:
    """``["horizon=20", "start=random", "target_kwargs={'level': 0.6}"]`` -> a dict of env overrides.

    Values are Python literals where they parse as one, else strings. A piece without ``=`` raises
    ``ValueError`` naming it.
    """
    import ast

    out = {}
    for item in items or ():
        key, eq, text = str(item).partition("=")
        if not eq or not key.strip():
            raise ValueError(f"env override must be key=value, got {item!r}")
        try:
            out[key.strip()] = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError):
            out[key.strip()] = text.strip()
    return out


#: Two-sided 95% Student-t quantiles t_{0.975, df} for df = 1..30.
_T975 = (
    12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281,
    2.2010, 2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860,
    2.0796, 2.0739, 2.0687, 2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423,
)  # fmt: skip


def student_t_975(df: int) -> float:
    """``t_{0.975}`` of Student's t with ``df`` degrees of freedom (table to 30, Cornish-Fisher beyond)."""
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {df!r}")
    if df <= 30:
        return _T975[df - 1]
    z = 1.959963984540054
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def mean_ci(values) -> tuple[float, float]:
    """Mean and half-width of the 95% t confidence interval of the mean (0 for a single value)."""
    v = np.asarray(values, dtype=np.float64)
    m = float(v.mean())
    if len(v) < 2:
        return m, 0.0
    return m, float(student_t_975(len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


# ---------------------------------------------------------------------------------------- running
@dataclass
class RunRecord:
    """One episode of one policy: per-step metrics (index 0 = after reset), steps actually run."""

    policy: str
    seed: int
    metrics: dict[str, np.ndarray]
    steps: int
    terminated: bool
    wall_time: float


@dataclass
class EvaluationResult:
    env_id: str
    policies: list[str]
    seeds: list[int]
    env_kwargs: dict
    runs: list[RunRecord] = field(default_factory=list)
    interrupted: bool = False

    def runs_of(self, policy: str) -> list[RunRecord]:
        return [r for r in self.runs if r.policy == policy]

    @property
    def metric_names(self) -> list[str]:
        return list(self.runs[0].metrics) if self.runs else []

    def stacked(self, policy: str, metric: str) -> np.ndarray:
        """``(n_seeds, n_steps + 1)`` array of one metric, episodes padded with their last value."""
        rows = [r.metrics[metric] for r in self.runs_of(policy)]
        n = max(len(r) for r in rows)
        return np.stack([np.concatenate([r, np.full(n - len(r), r[-1])]) for r in rows])


def _scalar_metrics(info: dict) -> dict[str, float]:
    out = {}
    for k, v in info.items():
        if isinstance(v, (bool, np.bool_)):
            continue
        if isinstance(v, (int, float, np.integer, np.floating)) or (isinstance(v, np.ndarray) and v.size == 1):
            out[k] = float(v)
    return out


def evaluate(
    env_id: str,
    policies,
    seeds,
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
    progress: bool = True,
    vector: bool = False,
) -> EvaluationResult:
    """Run every policy spec (``"name"`` or ``"name:arg"`` of :data:`agents.POLICIES`) on every seed.

    Each run: ``gym.make(env_id, **env_kwargs)``, ``policy.reset()``, ``env.reset(seed=seed)``, then
    ``policy.predict(obs, deterministic=True)`` until the episode ends or ``max_steps``. With
    ``vector=True`` all seeds of a policy run at once in ``gym.make_vec`` (the env's native vector env
    where it registers one, else a ``SyncVectorEnv``), the policy predicting on the batch; the episodes are
    the same, and each run's wall time is the batch's divided by the number of seeds. Ctrl-C stops the
    evaluation cleanly: the finished runs are kept and ``result.interrupted`` is set.
    """
    import gymnasium as gym
    from tqdm.auto import tqdm

    import clarity_gym  # noqa: F401  (registers the env ids)
    from agents import make_policy

    env_kwargs = dict(env_kwargs or {})
    policies, seeds = list(policies), [int(s) for s in seeds]
    if not policies or not seeds:
        raise ValueError(f"need at least one policy and one seed, got policies={policies!r}, seeds={seeds!r}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
    result = EvaluationResult(env_id, policies, seeds, env_kwargs)
    env = gym.make(env_id, **env_kwargs)
    try:
        horizon = env.spec.max_episode_steps or getattr(getattr(env.unwrapped, "config", None), "n_steps", None)
        limits = [x for x in (max_steps, horizon) if x]
        per_run = min(limits) if limits else None
        built = {spec: make_policy(spec, env) for spec in policies}  # fail fast on a bad spec
        total = per_run * len(policies) * len(seeds) if per_run else None
        bar = tqdm(total=total, disable=not progress, unit="step", dynamic_ncols=True)
        try:
            for spec, policy in built.items():
                if vector:
                    bar.set_postfix_str(f"{spec} seeds {seeds[0]}..{seeds[-1]}")
                    result.runs.extend(_run_vector(env_id, env_kwargs, spec, policy, seeds, max_steps, per_run, bar))
                    continue
                for seed in seeds:
                    bar.set_postfix_str(f"{spec} seed {seed}")
                    run = _run_episode(env, spec, policy, seed, max_steps, bar)
                    result.runs.append(run)
                    if per_run and run.steps < per_run:  # ended early: keep the bar's total right
                        bar.update(per_run - run.steps)
        except KeyboardInterrupt:
            result.interrupted = True
        finally:
            bar.close()
    finally:
        env.close()
    return result


def _run_episode(env, spec, policy, seed, max_steps, bar) -> RunRecord:
    t0 = time.perf_counter()
    policy.reset()
    obs, info = env.reset(seed=seed)
    rows = [{**_scalar_metrics(info), "return": 0.0}]
    ret, n, terminated = 0.0, 0, False
    while True:
        action, _ = policy.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        ret += float(reward)
        n += 1
        rows.append({**_scalar_metrics(info), "return": ret})
        bar.update(1)
        if terminated or truncated or (max_steps is not None and n >= max_steps):
            break
    keys = [k for k in rows[-1] if all(k in r for r in rows)]
    metrics = {k: np.array([r[k] for r in rows]) for k in keys}
    return RunRecord(spec, seed, metrics, n, bool(terminated), time.perf_counter() - t0)


def _run_vector(env_id, env_kwargs, spec, policy, seeds, max_steps, per_run, bar) -> list[RunRecord]:
    import gymnasium as gym

    B = len(seeds)
    native = gym.spec(env_id).vector_entry_point is not None
    venv = gym.make_vec(env_id, num_envs=B, vectorization_mode="vector_entry_point" if native else "sync", **env_kwargs)
    try:
        t0 = time.perf_counter()
        obs, info = venv.reset(seed=seeds)
        rows = [[{**_scalar_metrics(_row(info, i, B)), "return": 0.0}] for i in range(B)]
        ret, steps = np.zeros(B), np.zeros(B, dtype=np.int64)
        done, terminated = np.zeros(B, bool), np.zeros(B, bool)
        state, start = None, np.ones(B, bool)
        while not done.all():
            action, state = policy.predict(obs, state=state, episode_start=start, deterministic=True)
            start = np.zeros(B, bool)
            obs, reward, term, trunc, info = venv.step(action)
            reward, term, trunc = (np.asarray(a).reshape(B) for a in (reward, term, trunc))
            live = np.flatnonzero(~done)
            for i in live:
                ret[i] += float(reward[i])
                steps[i] += 1
                rows[i].append({**_scalar_metrics(_row(info, i, B)), "return": ret[i]})
            bar.update(len(live))
            ended = ~done & (term | trunc | ((steps >= max_steps) if max_steps is not None else False))
            terminated |= ended & term
            done |= ended
        wall = (time.perf_counter() - t0) / B
    finally:
        venv.close()
    if per_run:
        bar.update(int(np.sum(np.maximum(per_run - steps, 0))))
    runs = []
    for i, seed in enumerate(seeds):
        keys = [k for k in rows[i][-1] if all(k in r for r in rows[i])]
        metrics = {k: np.array([r[k] for r in rows[i]]) for k in keys}
        runs.append(RunRecord(spec, seed, metrics, int(steps[i]), bool(terminated[i]), wall))
    return runs


def _row(info: dict, i: int, B: int) -> dict:
    """Env ``i``'s entries of a vector env's ``info`` dict (per-env arrays; ``_key`` masks skipped)."""
    out = {}
    for k, v in info.items():
        if k.startswith("_") or isinstance(v, dict):
            continue
        a = np.asarray(v)
        if a.shape[:1] == (B,):
            out[k] = a[i]
    return out


# --------------------------------------------------------------------------------------- reporting
def summary_rows(result: EvaluationResult, metrics=None) -> list[dict]:
    """Per policy: final and time-averaged value (mean, 95% CI half-width over seeds) of each summary
    metric (``metrics``; default ``mean_error``, ``mean_deficit`` where the env reports them), the final
    return, mean steps, and wall time. An unrecorded metric raises ``ValueError`` naming it."""
    if metrics is None:
        names = [m for m in SUMMARY_METRICS if m in result.metric_names]
    else:
        names = list(metrics)
        bad = [m for m in names if result.runs and m not in result.metric_names]
        if bad:
            raise ValueError(f"metrics {bad} were not recorded; recorded: {result.metric_names}")
    names = [m for m in names if m != "return"]
    out = []
    for spec in result.policies:
        runs = result.runs_of(spec)
        if not runs:
            continue
        row = {"policy": spec, "seeds": len(runs)}
        for m in names:
            a = result.stacked(spec, m)
            row[f"{m}_final"] = mean_ci(a[:, -1])
            row[f"{m}_avg"] = mean_ci(a[:, 1:].mean(1) if a.shape[1] > 1 else a[:, 0])
        row["return"] = mean_ci([r.metrics["return"][-1] for r in runs])
        row["steps"] = float(np.mean([r.steps for r in runs]))
        row["wall_s"] = float(sum(r.wall_time for r in runs))
        out.append(row)
    return out


def seed_averages(result: EvaluationResult, policy: str, metric: str) -> dict[int, float]:
    """Per seed, ``policy``'s time-averaged ``metric`` over its episode (steps 1..n; the reset value
    alone for an episode of no steps)."""
    out = {}
    for r in result.runs_of(policy):
        v = r.metrics[metric]
        out[r.seed] = float(v[1:].mean() if len(v) > 1 else v[0])
    return out


def paired_differences(result: EvaluationResult, policy: str, metric: str = "mean_deficit") -> list[dict]:
    """``policy`` against every other policy on the seeds both ran: per seed the difference of the
    time-averaged ``metric`` (``policy`` minus the other), its mean and 95% t CI half-width over seeds
    (``diff``), and the relative change ``diff / mean(other)`` (``relative``). Seeds pair the episodes
    (same start and target map), so the CI is far tighter than comparing the two policies' own CIs.
    An unknown policy or metric raises ``ValueError`` naming it."""
    if policy not in result.policies:
        raise ValueError(f"policy {policy!r} is not in this evaluation: {result.policies}")
    if result.runs and metric not in result.metric_names:
        raise ValueError(f"metric {metric!r} was not recorded; recorded: {result.metric_names}")

    mine = seed_averages(result, policy, metric)
    rows = []
    for other in result.policies:
        if other == policy:
            continue
        theirs = seed_averages(result, other, metric)
        seeds = sorted(set(mine) & set(theirs))
        if not seeds:
            continue
        d = np.array([mine[s] - theirs[s] for s in seeds])
        ref = float(np.mean([theirs[s] for s in seeds]))
        diff = mean_ci(d)
        rows.append(
            {
                "policy": f"{policy} - {other}",
                "seeds": len(seeds),
                f"{metric}_avg_diff": diff,
                "relative_%": (100 * diff[0] / ref, 100 * diff[1] / abs(ref)) if ref else (float("nan"), float("nan")),
                "ci_excludes_0": bool(abs(diff[0]) > diff[1]),
            }
        )
    return rows


def seed_independent_policies(result: EvaluationResult) -> list[str]:
    """Policies (with more than one run) whose runs all recorded exactly the same metrics."""
    out = []
    for spec in result.policies:
        runs = result.runs_of(spec)
        first = runs[0].metrics if runs else {}
        if len(runs) > 1 and all(
            r.metrics.keys() == first.keys() and all(np.array_equal(r.metrics[k], first[k]) for k in first) for r in runs
        ):
            out.append(spec)
    return out


def _cell(v) -> str:
    if isinstance(v, tuple):
        return f"{v[0]:+.4f} ± {v[1]:.4f}"
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def format_table(rows: list[dict]) -> str:
    """A fixed-width text table of :func:`summary_rows`; ``a ± b`` is the mean and 95% CI half-width."""
    if not rows:
        return "(no finished runs)"
    cols = [c for c in rows[0] if c != "policy"]
    table = [["policy", *cols]] + [[r["policy"], *(_cell(r[c]) for c in cols)] for r in rows]
    widths = [max(len(line[i]) for line in table) for i in range(len(cols) + 1)]
    lines = [
        "  ".join(s.ljust(w) if i == 0 else s.rjust(w) for i, (s, w) in enumerate(zip(line, widths))) for line in table
    ]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def write_csv(result: EvaluationResult, path: Path) -> Path:
    """Long-format CSV: one row per (policy, seed, step) with every recorded metric."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = result.metric_names
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "seed", "step", *names])
        for r in result.runs:
            for i in range(len(r.metrics[names[0]])):
                w.writerow([r.policy, r.seed, i, *(repr(float(r.metrics[m][i])) for m in names)])
    return path


def plot_metric(result: EvaluationResult, path: Path, metric: str | None = None) -> Path:
    """PNG of ``metric`` (default ``mean_error``, i.e. mean(q - q_T), when recorded) against time: mean over
    seeds with a 95% CI band, one line per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = result.metric_names
    metric = metric or next((m for m in ("mean_error", "mean_deficit") if m in names), "return")
    if metric not in names:
        raise ValueError(f"metric {metric!r} was not recorded; recorded: {names}")
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for spec in result.policies:
        if not result.runs_of(spec):
            continue
        a = result.stacked(spec, metric)
        x = result.stacked(spec, "t")[0] if "t" in names else np.arange(a.shape[1])
        m = a.mean(0)
        half = student_t_975(len(a) - 1) * a.std(0, ddof=1) / math.sqrt(len(a)) if len(a) > 1 else 0 * m
        ax.plot(x, m, label=spec)
        ax.fill_between(x, m - half, m + half, alpha=0.25)
    if metric == "mean_error":
        ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("t [s]" if "t" in names else "step")
    ax.set_ylabel({"mean_error": "mean(q - q_T)"}.get(metric, metric))
    ax.set_title(f"{result.env_id}: {len(result.seeds)} seeds, mean and 95% CI")
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
