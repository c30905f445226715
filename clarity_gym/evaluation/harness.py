"""Run policies on the same fixed seeds of an env id and keep each episode's per-step metrics.

The metrics are the numeric entries of the env's ``info`` (the coverage env: ``mean_error`` =
mean(q - q_T), the paper's Fig. 2d, ``mean_deficit``, ``fraction_at_target``) plus the running ``return``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from .._signals import held_signals
from .chunks import DEFAULT_CHUNK, ChunkResult, RunRecord, plan_chunks, run_local
from .headline import task_metrics
from .runner import rollout, scalar_entries

__all__ = ["MAX_RUNS", "EvaluationResult", "RunRecord", "check_runs", "evaluate"]

#: Runs (policies x seeds) an evaluation or a sweep (cells x seeds) does unless told more (``--max-runs``).
MAX_RUNS = 100_000


def check_runs(what: str, runs: int, max_runs: int | None, flag: str = "max_runs") -> None:
    """``ValueError`` naming ``what`` (how the count is made up) and the limit when ``runs`` exceeds
    ``max_runs`` (``None``: no limit)."""
    if max_runs is not None and runs > max_runs:
        raise ValueError(f"{what} = {runs} runs is over the limit of {max_runs} runs; pass "
                         f"{flag}{' ' if flag.startswith('-') else '='}{runs} to run them")




@dataclass
class EvaluationResult:
    env_id: str
    policies: list[str]
    seeds: list[int]
    env_kwargs: dict
    runs: list[RunRecord] = field(default_factory=list)
    interrupted: bool = False
    #: The task's headline metrics (:func:`~.headline.task_metrics`) that the env records: the table's and plot's
    #: default, and each run's first metrics (so the CSV's first columns).
    headline: list[str] = field(default_factory=list)

    def runs_of(self, policy: str) -> list[RunRecord]:
        return [r for r in self.runs if r.policy == policy]

    @property
    def metric_names(self) -> list[str]:
        return list(self.runs[0].metrics) if self.runs else []

    def stacked(self, policy: str, metric: str) -> np.ndarray:
        """``(n_seeds, n_steps + 1)`` array of one metric; an episode that ended before the longest one is
        padded with its last value."""
        rows = [r.metrics[metric] for r in self.runs_of(policy)]
        n = max(len(r) for r in rows)
        return np.stack([np.concatenate([r, np.full(n - len(r), r[-1])]) for r in rows])


def evaluate(
    env_id: str,
    policies: Mapping,
    seeds,
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
    progress: bool = True,
    vector: bool = False,
    metrics: Sequence[str] | None = None,
    on_run: Callable[[RunRecord], None] | None = None,
    chunk: int | None = None,
    executor: Callable[[list], Iterable[ChunkResult]] | None = None,
    max_runs: int | None = MAX_RUNS,
) -> EvaluationResult:
    """Run every policy on every seed: ``policies`` maps a label to an object with SB3's ``predict`` or to
    a factory ``env -> such an object`` (called with the evaluation env before any run, so a bad policy
    fails first).

    Each run: ``gym.make(env_id, **env_kwargs)``, then :func:`~clarity_gym.evaluation.runner.rollout`
    (``predict(..., deterministic=True)``) until the episode ends or ``max_steps``. With ``vector=True``
    the seeds of a policy run ``chunk`` at a time (default :data:`~.chunks.DEFAULT_CHUNK`), each chunk in
    one ``gym.make_vec`` (:func:`~.chunks.run_chunk`: the env's native vector env where it registers one,
    else a ``SyncVectorEnv``), the policy predicting on the batch; the episodes are the same to float
    rounding, and each run's wall time is its chunk's divided by the chunk's seeds. A tqdm bar counts the
    steps. Ctrl-C stops the evaluation cleanly: the finished runs are kept and ``result.interrupted`` is
    set.

    ``executor(chunks)`` runs the chunks elsewhere (implies ``vector``; e.g.
    :class:`clarity_gym.distributed.RayExecutor`), yielding each :class:`~.chunks.ChunkResult` once, in any
    order; it needs factories (specs), not policy objects. The bar then counts finished episodes, and the
    runs are put back in policy and seed order at the end, so the result equals the local one.

    ``metrics``: names that must be recorded (an ``info`` entry at reset, or ``return``), checked before any
    run (``ValueError`` naming the missing ones). ``on_run(record)`` is called as each run finishes (e.g.
    :class:`~clarity_gym.evaluation.report.CsvWriter`'s ``add``), so a crash keeps what it wrote; a run is
    added to the result and handed to ``on_run`` with Ctrl-C and SIGTERM held, so both or neither have it.
    More than ``max_runs`` runs (policies x seeds; ``None``: no limit) is a ``ValueError`` before any.
    """
    import gymnasium as gym
    from .._progress import progress_bar

    import clarity_gym  # noqa: F401  (registers the env ids)

    if not isinstance(policies, Mapping):
        raise TypeError(f"policies must map labels to policies or factories env -> policy, got {policies!r}")
    env_kwargs = dict(env_kwargs or {})
    labels = list(policies)
    if hasattr(seeds, "__len__"):  # counted before the seeds are
        check_runs(f"{len(labels)} policies x {len(seeds)} seeds", len(labels) * len(seeds), max_runs)
    seeds = [int(s) for s in seeds]
    check_runs(f"{len(labels)} policies x {len(seeds)} seeds", len(labels) * len(seeds), max_runs)
    if not labels or not seeds:
        raise ValueError(f"need at least one policy and one seed, got policies={labels!r}, seeds={seeds!r}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
    vector = vector or executor is not None
    if executor is not None:
        live = [label for label, p in policies.items() if hasattr(p, "predict")]
        if live:
            raise TypeError(f"an executor ships policy factories (specs), not policy objects: {live}")
    chunks = plan_chunks(policies, env_id, seeds, chunk or DEFAULT_CHUNK, env_kwargs, max_steps) if vector else None
    result = EvaluationResult(env_id, labels, seeds, env_kwargs)
    env = gym.make(env_id, **env_kwargs)
    try:
        horizon = env.spec.max_episode_steps or getattr(getattr(env.unwrapped, "config", None), "n_steps", None)
        limits = [x for x in (max_steps, horizon) if x]
        per_run = min(limits) if limits else None
        built = {label: p if hasattr(p, "predict") else p(env) for label, p in policies.items()}
        recorded = [*scalar_entries(env.reset(seed=seeds[0])[1]), "return"]
        result.headline = [m for m in task_metrics(env) if m in recorded]
        if metrics:
            missing = [m for m in metrics if m not in recorded]
            if missing:
                raise ValueError(f"metrics {missing} are not recorded by {env_id}; recorded: {recorded}")

        seen = set()

        def finished(record):
            if (record.policy, record.seed) in seen:
                raise RuntimeError(f"run {record.policy!r} seed {record.seed} came back twice")
            lead = [m for m in result.headline if m in record.metrics]  # the headline columns first
            record.metrics = {**{m: record.metrics[m] for m in lead}, **record.metrics}
            with held_signals():
                seen.add((record.policy, record.seed))
                result.runs.append(record)
                if on_run is not None:
                    on_run(record)

        if executor is not None:
            bar = progress_bar(total=len(labels) * len(seeds), disable=not progress, unit="episode", dynamic_ncols=True)
        else:
            total = per_run * len(labels) * len(seeds) if per_run else None
            bar = progress_bar(total=total, disable=not progress, unit="step", dynamic_ncols=True)
        try:
            if vector:
                _run_chunks(chunks, executor, bar, per_run, finished)
            else:
                for label, policy in built.items():
                    for seed in seeds:
                        bar.set_postfix_str(f"{label} seed {seed}")
                        ep = rollout(policy, env, seed, max_steps=max_steps, bar=bar)
                        finished(RunRecord.from_episode(label, ep))
                        if per_run and ep.steps < per_run:  # ended early: keep the bar's total right
                            bar.update(per_run - ep.steps)
        except KeyboardInterrupt:
            result.interrupted = True
        finally:
            bar.close()
    finally:
        env.close()
    order = {(label, s): i for i, (label, s) in enumerate((label, s) for label in labels for s in seeds)}
    result.runs.sort(key=lambda r: order[r.policy, r.seed])
    return result


def _run_chunks(chunks, executor, bar, per_run, finished) -> None:
    """Each chunk's runs to ``finished`` as it comes back; the bar counts steps in this process, else
    episodes (with the chunks done and the nodes that ran them)."""
    results = run_local(chunks, bar) if executor is None else executor(chunks)
    nodes, done = set(), 0
    try:
        for res in results:
            for record in res.records:
                finished(record)
            done += 1
            if executor is not None:
                nodes.add(res.node)
                bar.update(len(res.records))
                bar.set_postfix_str(f"chunks {done}/{len(chunks)} on {len(nodes)} node{'s' * (len(nodes) > 1)}")
            elif per_run:  # episodes that ended early: keep the bar's total right
                bar.update(int(sum(max(per_run - r.steps, 0) for r in res.records)))
    finally:
        close = getattr(results, "close", None)
        if close is not None:
            close()
