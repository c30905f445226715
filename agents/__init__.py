"""Policies for clarity_gym envs: the paper's baselines and RL agents, behind one contract
(:class:`agents.base.Policy`, SB3's ``predict``) and one registry (:func:`agents.make_policy`)."""

from .base import POLICIES, Policy, make_policy, register_policy

__all__ = ["POLICIES", "Policy", "make_policy", "register_policy"]
