"""Gymnasium environments of clarity_gym."""

from .coverage import ClarityCoverageEnv, CoverageConfig, CoverageModel

__all__ = ["ClarityCoverageEnv", "CoverageConfig", "CoverageModel"]
