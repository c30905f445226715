"""``ClarityPerceive-v0`` / ``ClarityPerceiveDubins-v0``: gather clarity in a current-swept sensing
region within a fixed time (paper Sec. IV-C, Fig. 3); the single env and its native vector env, both
shells over :class:`~clarity_gym.envs.perceive.model.PerceiveModel`."""

from __future__ import annotations

import numpy as np

from ..base import ModelEnv
from ..vector import ModelVectorEnv
from .config import RESET_KEYS, SPACE_KEYS, PerceiveConfig
from .model import PerceiveModel
from .viewer import PerceiveViewer

__all__ = ["ClarityPerceiveEnv", "ClarityPerceiveVectorEnv"]


class ClarityPerceiveEnv(ModelEnv):
    """Reach a target clarity ``q*`` of a quantity only measurable inside a current-swept square
    (Agrawal & Panagou, Fig. 3).

    ## Description
    A robot in ``[-3, 3]^2`` is pushed by an ocean current ``w = (max(0, 3 x2), -0.5)`` m/s. Inside the
    green square ``[-1, 1] x [1, 3]`` it measures a scalar ``m`` (``C = 1``, ``R = 1``; ``C = 0`` outside);
    ``m`` drifts with ``Q = 0.001``. The clarity of its estimate obeys ``dq/dt = gamma (1 - q)^2 - Q q^2``
    (eq. clarity_dynamics), integrated exactly. Starting at ``(-2, -2)`` with ``q0 = 0``, the task is to
    have ``q(T) >= q* = 0.7`` at ``T = 10`` s. The current in the square (3 to 9 m/s) is stronger than the
    robot, so it has to loop back through the square.

    Two vehicles: ``ClarityPerceive-v0``, a single integrator ``dx = u + w``, ``|u_i| <= 2`` m/s; and
    ``ClarityPerceiveDubins-v0``, a Dubins boat at ``v = 2`` m/s, turn rate ``|u| <= 1`` rad/s, heading 0.

    ## Action space
    Single integrator: ``Box(-1, 1, (2,), float32)``, the velocity per axis as a fraction of ``max_speed``.
    Dubins: ``Box(-1, 1, (1,))``, the turn rate as a fraction of ``max_turn_rate``. Out-of-box actions are
    clipped; NaN or inf raise ``ValueError``.

    ## Observation space
    | key          | space                          | meaning                                      |
    |--------------|--------------------------------|----------------------------------------------|
    | `state`      | `Box(bounds, (2,))` (Dubins `(3,)`, heading in [-pi, pi]) | robot state      |
    | `clarity`    | `Box(0, 1, (1,))`              | clarity ``q`` of the estimate of ``m``       |
    | `time_to_go` | `Box(0, T, (1,))`              | ``T - t`` (s): the task is time-limited      |

    ## Reward
    ``reward="gain"`` (default): the per-step clarity increase, so the return is ``q(T) - q0``;
    ``"terminal"``: ``q(T)`` at the last step, 0 before. ``info`` has ``q``, ``t``, ``in_region``,
    ``reached`` (``q >= q*`` now), the reward's term (``reward_clarity_gain``, or ``reward_terminal_clarity``)
    and ``is_success`` (``q(T) >= q*`` at the end: was ``q*`` perceived; False before the end). Every
    value is a number, reset and step infos have the same keys.

    ## Episode end
    Terminates after ``round(T / dt)`` steps (the time is part of the observation); never truncates.

    ## Arguments
    ``gym.make("ClarityPerceive-v0", render_mode=None, **config)`` with any field of
    :class:`PerceiveConfig`; ``reset(options={...})`` changes fields from that reset on (except
    ``bounds``, ``dynamics``, ``horizon``, which fix the spaces). Unknown keys and invalid values raise
    ``ValueError`` naming them. ``clarity_gym.oracle.tasks.make_problem(config)`` gives the oracle's problem
    for this task.

    ## Random starts
    ``start="random"`` (uniform over the domain), ``heading="random"`` (uniform in ``[-pi, pi)``) and
    ``q0="random"`` (uniform over ``q0_range``, default ``(0, 0.5)``) draw each episode's start from the
    env's generator; ``split="train" | "val" | "test"`` draws them from a generator seeded by an episode
    seed in that split's range of :data:`~clarity_gym.envs.perceive.config.SPLITS`, so the three splits'
    starts never coincide. ``ClarityPerceiveRandom-v0`` and ``ClarityPerceiveDubinsRandom-v0`` are the
    random-start variants on the training split (evaluate with ``split="test"``);
    :class:`clarity_gym.wrappers.OracleGap` reports each episode's gap to the HJB optimum.

    ## Vector env
    ``gym.make_vec(id, num_envs=N, **config)`` gives :class:`ClarityPerceiveVectorEnv`, bitwise equal to
    ``N`` single envs; ``env_configs`` may give each env its own ``start``, ``heading``, ``q0``,
    ``q0_range``, ``split``; ``state`` is every env's model state as one batch.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    env_id = "ClarityPerceive-v0"
    config_cls = PerceiveConfig
    model_cls = PerceiveModel
    space_keys = SPACE_KEYS
    reset_keys = RESET_KEYS

    @staticmethod
    def batch_info(config, metrics, reward, done):
        term = "clarity_gain" if config.reward == "gain" else "terminal_clarity"
        return {**metrics, f"reward_{term}": reward, "is_success": metrics["reached"] & done}

    @classmethod
    def make_viewer(cls, config, render_mode):
        return PerceiveViewer(config, render_mode, cls.metadata["render_fps"])


class ClarityPerceiveVectorEnv(ModelVectorEnv):
    """``num_envs`` perceivability tasks (:class:`ClarityPerceiveEnv`) on one leading batch axis (numpy,
    float64). Arguments, seeding, autoreset and info layout: :class:`~clarity_gym.envs.vector.ModelVectorEnv`.
    """

    env_cls = ClarityPerceiveEnv

    @property
    def state(self):
        """Every env's current model state as one batch (a copy; ``None`` before the first ``reset``)."""
        if self._chunks is None:
            return None
        return self._gather(np.arange(self.num_envs))
