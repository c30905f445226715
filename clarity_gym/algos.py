"""The Stable-Baselines3 algorithms that clarity_gym trains and loads, by name."""

from __future__ import annotations

__all__ = ["ALGOS", "algo_class", "check_algo"]

ALGOS = ("ppo", "sac")


def check_algo(algo) -> str:
    """``algo`` if it is one of :data:`ALGOS`, else ``ValueError`` naming them."""
    if not isinstance(algo, str) or algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    return algo


def algo_class(algo: str):
    """The SB3 class of ``algo`` (``"ppo"``: ``PPO``, ``"sac"``: ``SAC``)."""
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}[check_algo(algo)]
