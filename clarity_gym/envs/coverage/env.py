"""``ClarityCoverage-v0``: cover a map to a target clarity (paper Sec. IV-B, Fig. 2); the single env and
its native vector env, both shells over :class:`~clarity_gym.envs.coverage.model.CoverageModel`."""

from __future__ import annotations

from ..base import ModelEnv
from ..vector import ModelVectorEnv
from .config import RESET_KEYS, SPACE_KEYS, CoverageConfig
from .model import CoverageModel
from .viewer import CoverageViewer

__all__ = ["ClarityCoverageEnv", "ClarityCoverageVectorEnv"]


class ClarityCoverageEnv(ModelEnv):
    """Cover a region to a target clarity with a mobile sensor (Agrawal & Panagou, Fig. 2).

    ## Description
    A robot (single integrator at up to ``max_speed`` = 0.5 m/s, or a Dubins boat) carries a disk sensor
    (radius 0.1 m, ``C = 1``, ``R = 0.5``) over the unit square split into 50 x 50 cells. Each cell holds an
    independent scalar whose clarity obeys ``dq/dt = gamma (1 - q)^2 - Q q^2`` with ``gamma = C^2 / R`` inside
    the footprint and 0 outside (eq. clarity_dynamics), integrated exactly. Cells start at ``q0 = 0.1`` and
    have target clarities ``q_T`` (default: 0.8 / 0.5 / 0.2 in vertical strips split at x = 0.3, 0.7).

    ## Action space
    ``Box(-1, 1, (2,), float32)``: velocity as a fraction of ``max_speed``; the commanded speed is limited
    to ``max_speed``. Out-of-box actions are clipped; NaN or inf raise ``ValueError``. Dubins:
    ``Box(-1, 1, (1,))``, the turn rate as a fraction of ``max_turn_rate``.

    ## Observation space (``obs_type="dict"``), float32
    | key       | space                                   | meaning                           |
    |-----------|-----------------------------------------|-----------------------------------|
    | `state`   | `Box(grid low, grid high, (2,))` (Dubins: `(3,)`, heading in [-pi, pi]) | robot state |
    | `clarity` | `Box(0, 1, (nx * ny,))`                 | current clarity q, the [ix, iy] map flattened (C order) |
    | `target`  | `Box(0, 1, (nx * ny,))`                 | target clarity q_T, flattened likewise |

    Maps are flat so SB3's policies and ``check_env`` take them as they are; ``obs_maps(obs, grid_shape)``
    reshapes them to ``(nx, ny)``.

    ``obs_type="ego"`` (for learning): the deficit in a window around the robot, the deficit and target
    maps pooled to ``ego_pool`` blocks (16 x 16) and the scaled position; see
    :mod:`clarity_gym.envs.coverage.observations`.

    ``obs_type="flat"``: the ``dict`` content as one float32 ``Box`` (``state``, ``clarity``, ``target``,
    then the ``obs_keys`` maps, each flattened); ``"ego_flat"``: the ``ego`` content likewise
    (``position``, ``local_deficit``, ``global_deficit``, ``global_target``, ``global_<obs_key>``).
    ``env.unwrapped.model.flat_layout()`` gives ``[(key, slice)]``; :func:`clarity_gym.envs.flat.unflatten`
    splits a flat observation back into the dict.

    ## Reward
    The per-step decrease of the mean clarity deficit ``D = mean_p max(q_T(p) - q(p), 0)``; an episode's
    return is ``D_0 - D_T``. ``info["reward_deficit_decrease"]`` is that term; ``info`` also has ``mean_deficit``,
    ``mean_error`` (``mean(q - q_T)``, the paper's Fig. 2d), ``fraction_at_target`` and ``t``.

    ## Episode end
    Terminates when every cell meets its target (``terminate_at_target``); truncates after
    ``round(horizon / dt)`` steps (50 s at 0.1 s).

    ## Arguments
    ``gym.make("ClarityCoverage-v0", render_mode=None, **config)`` with any field of
    :class:`CoverageConfig`; ``reset(options={...})`` changes fields from that reset on (except
    ``grid_shape``, ``bounds``, ``dynamics``, ``obs_type``, ``ego_pool``, which fix the spaces). Unknown
    keys and invalid values raise ``ValueError`` naming them.

    ## Vector env
    ``gym.make_vec("ClarityCoverage-v0", num_envs=N, **config)`` gives :class:`ClarityCoverageVectorEnv`:
    the same model on a ``(N, nx, ny)`` batch, float32 maps by default (``dtype="float64"`` for bitwise
    parity with ``N`` single envs), ``device=`` for torch, ``env_configs`` with per-env ``start``,
    ``heading``, ``target``, ``target_kwargs``, ``q0``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}
    env_id = "ClarityCoverage-v0"
    config_cls = CoverageConfig
    model_cls = CoverageModel
    space_keys = SPACE_KEYS
    reset_keys = RESET_KEYS

    @staticmethod
    def batch_info(config, metrics, reward, done):
        return {**metrics, "reward_deficit_decrease": reward}

    @classmethod
    def make_viewer(cls, config, render_mode):
        return CoverageViewer(config.render_size, render_mode, cls.metadata["render_fps"])

    @staticmethod
    def trail_points(state):
        return state.x[:, 0, :2]

    @staticmethod
    def draw(viewer, model, state, trail):
        return viewer.draw(model.grid, state.q, state.q_target, state.x[0], model.config.footprint_radius, trail)


class ClarityCoverageVectorEnv(ModelVectorEnv):
    """``num_envs`` coverage tasks (:class:`ClarityCoverageEnv`) on one leading batch axis.

    Arguments, seeding, autoreset and info layout: :class:`~clarity_gym.envs.vector.ModelVectorEnv`.
    ``dtype``: float type of the clarity and target maps, ``"float32"`` (default, half the memory
    traffic; observations agree with the single env's to float32 rounding) or ``"float64"`` (bitwise
    parity). Rewards and infos are float64 either way. ``device="cpu"`` / ``"cuda"`` runs the batch on
    torch. ``env_configs``: per-env ``start``, ``heading``, ``target``, ``target_kwargs``, ``q0``.
    """

    env_cls = ClarityCoverageEnv
    default_dtype = "float32"
