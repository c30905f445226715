"""The metrics an evaluation reports first: :data:`SUMMARY_METRICS` (the coverage task's) and each task's
own, declared by its config class as ``METRICS`` (:func:`task_metrics`)."""

from __future__ import annotations

__all__ = ["SUMMARY_METRICS", "task_metrics"]

#: Summary metrics, in table order, when the env's info has them.
SUMMARY_METRICS = ("mean_error", "mean_deficit")


def task_metrics(env) -> tuple[str, ...]:
    """The headline metrics ``env``'s task declares (its config class's ``METRICS``; the coverage ones,
    :data:`SUMMARY_METRICS`, when it declares none)."""
    return tuple(getattr(type(getattr(env.unwrapped, "config", None)), "METRICS", SUMMARY_METRICS))
