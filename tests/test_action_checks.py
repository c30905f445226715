"""One action check for every env form: a bad action gets the same ``ValueError`` from the single env,
the team env, the vector envs (native and robot rows) and the PettingZoo env."""

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401  (registers the ids)
from clarity_gym.envs.team.parallel import parallel_env

TEAM = "ClarityCoverageTeam-v0"

#: a bad value of one robot's action (shape (2,)) -> the error it gets everywhere
BAD = {
    "complex": (lambda: np.full(2, 0.5 + 1j), r"must be real numbers, got complex128 values"),
    "string": (lambda: np.array(["a", "b"]), r"must be real numbers, got <U1 values"),
    "nan": (lambda: np.array([np.nan, 0.0]), r"must be finite"),
    "inf": (lambda: np.array([0.0, -np.inf]), r"must be finite"),
    "shape": (lambda: np.zeros(3), r"must have shape"),
}


def _steppers():
    """(name, step(bad_row) -> raises) for each env form; every other action row is zero."""
    single = gym.make("ClarityCoverage-v0", grid_shape=(10, 10))
    team = gym.make(TEAM, n_robots=2, grid_shape=(10, 10))
    vec = gym.make_vec("ClarityCoverage-v0", 2, grid_shape=(10, 10))
    rows = gym.make_vec(TEAM, 2, robot_rows=True, n_robots=2, grid_shape=(10, 10))
    pz = parallel_env(TEAM, n_robots=2, grid_shape=(10, 10))
    for env in (single, team, vec, rows, pz):
        env.reset(seed=0)

    def rows_with(bad, n):  # row 0 bad, the others zero (a bad shape: every row has it)
        if bad.shape != (2,):
            return np.zeros((n, *bad.shape), bad.dtype)
        return np.stack([bad] + [np.zeros(2, bad.dtype)] * (n - 1))

    return {
        "single": lambda bad: single.step(bad),
        "team": lambda bad: team.step(rows_with(bad, 2)),
        "vector": lambda bad: vec.step(rows_with(bad, 2)),
        "robot-rows": lambda bad: rows.step(rows_with(bad, 2)),
        "pettingzoo": lambda bad: pz.step({"robot_0": bad, "robot_1": np.zeros(2)}),
    }


@pytest.mark.parametrize("kind", list(BAD))
def test_every_env_form_refuses_a_bad_action_alike(kind):
    make, message = BAD[kind]
    for form, step in _steppers().items():
        with pytest.raises(ValueError, match=message):
            step(make())
        # the env still steps after the refusal
        step_ok = step(np.zeros(2))
        assert step_ok is not None, form


def test_pettingzoo_names_the_agent():
    env = parallel_env(TEAM, n_robots=2, grid_shape=(10, 10))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action of robot_1 must be real numbers"):
        env.step({"robot_0": np.zeros(2), "robot_1": np.full(2, 1j)})
