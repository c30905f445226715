"""Headless evaluation: the one rollout loop (:mod:`.runner`), work in chunks of seeds run as one vector
env (:mod:`.chunks`, which the Ray backend :mod:`clarity_gym.distributed` ships), policies run on the same
fixed seeds of an env id (:mod:`.harness`), 95% confidence intervals over seeds and paired differences (:mod:`.stats`),
tables, CSV and PNG (:mod:`.report`).

Everything here runs any object with Stable-Baselines3's ``predict``; the registry of named policies is
``agents``, which the command line (:mod:`clarity_gym.commands`) composes with this package.
"""

from .chunks import DEFAULT_CHUNK, Chunk, ChunkResult, RunRecord, plan_chunks, run_chunk, run_local
from .harness import EvaluationResult, evaluate
from .headline import task_metrics
from .report import CsvWriter, default_metric, format_table, plot_metric, write_csv
from .runner import Episode, iter_episodes, rollout, run_episodes, scalar_entries
from .stats import (
    RELATIVE_CI,
    SUMMARY_METRICS,
    mean_ci,
    paired_differences,
    ratio_ci,
    seed_averages,
    seed_independent_policies,
    student_t_975,
    summary_rows,
)

__all__ = [
    "DEFAULT_CHUNK",
    "RELATIVE_CI",
    "SUMMARY_METRICS",
    "Chunk",
    "ChunkResult",
    "CsvWriter",
    "Episode",
    "EvaluationResult",
    "RunRecord",
    "default_metric",
    "evaluate",
    "format_table",
    "iter_episodes",
    "mean_ci",
    "paired_differences",
    "plan_chunks",
    "plot_metric",
    "ratio_ci",
    "rollout",
    "run_chunk",
    "run_episodes",
    "run_local",
    "scalar_entries",
    "seed_averages",
    "seed_independent_policies",
    "student_t_975",
    "summary_rows",
    "task_metrics",
    "write_csv",
]
