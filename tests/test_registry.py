"""Every ``Clarity*`` id registers exactly these entry points, kwargs and step limits."""

import gymnasium as gym

import clarity_gym

_COVERAGE = ("clarity_gym.envs.coverage.env:ClarityCoverageEnv", "clarity_gym.envs.coverage.env:ClarityCoverageVectorEnv")
_TEAM = ("clarity_gym.envs.team.env:ClarityCoverageTeamEnv", "clarity_gym.envs.team.env:make_team_vector_env")
_LANDING = ("clarity_gym.envs.landing.env:ClarityLandingEnv", "clarity_gym.envs.landing.env:ClarityLandingVectorEnv")
_PERCEIVE = ("clarity_gym.envs.perceive.env:ClarityPerceiveEnv", "clarity_gym.envs.perceive.env:ClarityPerceiveVectorEnv")
_PERSISTENT = ("clarity_gym.envs.coverage.persistent:ClarityPersistentEnv",
               "clarity_gym.envs.coverage.persistent:ClarityPersistentVectorEnv")
_PERSISTENT_TEAM = ("clarity_gym.envs.team.persistent:ClarityPersistentTeamEnv",
                    "clarity_gym.envs.team.persistent:make_vector_env")

_DECAY = {
    "Q": 0.15, "R": 0.05, "grid_shape": (32, 32), "horizon": 10.0, "start": "random", "target": "random",
    "terminate_at_target": False,
}
_FIELD = {
    "Q": "hotspots", "Q_kwargs": {"base": 0.02, "peak": (0.5, 1.5)}, "R": 0.05, "field": "stgp",
    "field_kwargs": {"length_scale": 0.15}, "grid_shape": (32, 32), "horizon": 20.0,
    "obs_keys": ("estimate", "decay"), "split": "train", "start": "random", "target": "uniform",
    "target_kwargs": {"level": 0.8}, "terminate_at_target": False,
}

#: (entry_point, vector_entry_point), kwargs for every id, as registered before the table helper.
SNAPSHOT = {
    "ClarityCoverage-v0": (_COVERAGE, {}),
    "ClarityCoverageDecay-v0": (_COVERAGE, _DECAY),
    "ClarityFieldDecay-v0": (_COVERAGE, _FIELD),
    "ClarityPersistent-v0": (_PERSISTENT, {}),
    "ClarityPersistentTeam-v0": (_PERSISTENT_TEAM, {}),
    "ClarityCoverageTeam-v0": (_TEAM, {}),
    "ClarityCoverageTeamDecay-v0": (_TEAM, _DECAY),
    "ClarityLanding-v0": (_LANDING, {}),
    "ClarityPerceive-v0": (_PERCEIVE, {}),
    "ClarityPerceiveDubins-v0": (_PERCEIVE, {"dynamics": "dubins"}),
    "ClarityPerceiveRandom-v0": (_PERCEIVE, {"q0": "random", "split": "train", "start": "random"}),
    "ClarityPerceiveDubinsRandom-v0": (
        _PERCEIVE, {"dynamics": "dubins", "heading": "random", "q0": "random", "split": "train", "start": "random"},
    ),
}


def test_registry_matches_snapshot():
    registered = {env_id: spec for env_id, spec in gym.registry.items() if env_id.startswith("Clarity")}
    assert sorted(registered) == sorted(SNAPSHOT)
    assert clarity_gym.ENV_IDS == tuple(SNAPSHOT)
    for env_id, ((entry_point, vector_entry_point), kwargs) in SNAPSHOT.items():
        spec = registered[env_id]
        assert spec.entry_point == entry_point, env_id
        assert spec.vector_entry_point == vector_entry_point, env_id
        assert spec.max_episode_steps is None, env_id
        assert spec.kwargs == kwargs, env_id
        assert [type(v) for v in spec.kwargs.values()] == [type(kwargs[k]) for k in spec.kwargs], env_id


def test_registered_kwargs_are_copies():
    """Each id owns its kwargs: the two decay ids do not share one dict."""
    registry = gym.registry
    assert registry["ClarityCoverageDecay-v0"].kwargs is not registry["ClarityCoverageTeamDecay-v0"].kwargs
