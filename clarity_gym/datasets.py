"""Offline-RL datasets in Minari's format: episodes of any policy with SB3's ``predict`` (the baselines of
``agents``, a trained model) on an env id, with their observations, actions, rewards, ends and scalar
``info`` entries, written as a Minari dataset (arrow storage) that ``minari.load_dataset(ID)`` reads back and
whose ``recover_environment()`` makes the same env (id and config).

Needs ``minari`` (0.5) and ``pyarrow``: ``pip install 'clarity-gym[dataset]'``. Nothing here needs jax:
the episodes are handed to ``minari.create_dataset_from_buffers`` whole, not stepped through Minari's
``DataCollector`` (whose buffer needs ``minari[create]``, i.e. jax).

Where the data sets live: ``MINARI_DATASETS_PATH``, else ``~/.minari/datasets`` (Minari's rule).
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

__all__ = ["DATA_FORMAT", "INSTALL", "RecordResult", "check_dataset_id", "dataset_path", "episode_buffer",
           "record_dataset", "require_minari"]

#: How to install what this module needs.
INSTALL = "pip install 'clarity-gym[dataset]'"
#: Minari's storage this module writes: arrow needs only pyarrow (Minari's default, hdf5, needs h5py).
DATA_FORMAT = "arrow"
#: The key of the dataset's metadata under which this package records what made it.
METADATA_KEY = "clarity_gym"

# Minari's dataset ids, ``(namespace/)name-vN`` (minari.dataset.minari_dataset.DATASET_ID_RE), with the
# version required: Minari cannot make a dataset without one.
_DATASET_ID = re.compile(r"^(?:(?P<namespace>[-_\w][-_\w/]*[-_\w]+)/)?(?P<name>[-_\w]+?)-v(?P<version>\d+)$")


def require_minari(what: str = "a Minari dataset"):
    """The ``minari`` module, with pyarrow for its arrow storage; ``ValueError`` saying how to install them
    otherwise (one line)."""
    try:
        import minari
        import pyarrow  # noqa: F401  (the storage)
    except ImportError as e:
        raise ValueError(f"{what} needs minari and pyarrow ({e.name} is not installed): {INSTALL}") from None
    return minari


def check_dataset_id(dataset_id: str, flag: str = "dataset id") -> str:
    """``dataset_id`` if it is a Minari id ``namespace/name-vN`` (the namespace optional: ``name-vN``),
    else ``ValueError`` naming ``flag`` and the rule."""
    if not isinstance(dataset_id, str) or not _DATASET_ID.match(dataset_id) or "//" in dataset_id:
        raise ValueError(f"{flag} {dataset_id!r} is not a Minari dataset id: 'namespace/name-vN' or 'name-vN' "
                         "(letters, digits, '-' and '_'; the version N a whole number), e.g. 'clarity/coverage-greedy-v0'")
    return dataset_id


def dataset_path(dataset_id: str):
    """Where Minari keeps ``dataset_id`` (it may not exist): under ``MINARI_DATASETS_PATH``, else
    ``~/.minari/datasets``."""
    from minari.storage import get_dataset_path

    return get_dataset_path(dataset_id)


def _check_new(dataset_id: str, flag: str) -> None:
    path = dataset_path(dataset_id)
    if path.exists():
        raise ValueError(f"{flag}: a Minari dataset {dataset_id!r} already exists ({path}); choose another name "
                         f"or version, or delete it first (minari.delete_dataset({dataset_id!r}))")


def _stack(space, values: list):
    """Per-step values of ``space`` (a list) as Minari's buffers hold them: a dict (tuple) of stacked arrays
    for a ``Dict`` (``Tuple``) space, an array in the space's dtype otherwise."""
    from gymnasium import spaces

    if isinstance(space, spaces.Dict):
        return {k: _stack(sub, [v[k] for v in values]) for k, sub in space.spaces.items()}
    if isinstance(space, spaces.Tuple):
        return tuple(_stack(sub, [v[i] for v in values]) for i, sub in enumerate(space.spaces))
    if isinstance(space, (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
        return np.stack([np.asarray(v, dtype=space.dtype).reshape(space.shape) for v in values])
    return list(values)


def episode_buffer(episode, actions: Sequence, observation_space, action_space, episode_id: int | None = None):
    """A Minari ``EpisodeBuffer`` of an :class:`~clarity_gym.evaluation.Episode` recorded with its
    observations, and the ``actions`` its policy gave (one per step). An episode cut at ``max_steps`` is
    marked truncated at its last step; ``info`` holds the scalar entries (float64, flags 0/1) at reset and
    after each step."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    n = episode.steps
    if episode.observations is None or len(episode.observations) != n + 1:
        raise ValueError("the episode must be recorded with its observations (observations=True)")
    if len(actions) != n:
        raise ValueError(f"an episode of {n} steps has {n} actions, got {len(actions)}")
    ends = [False] * (n - 1)
    return EpisodeBuffer(
        id=episode_id,
        seed=episode.seed,
        observations=_stack(observation_space, episode.observations),
        actions=_stack(action_space, list(actions)),
        rewards=[float(r) for r in episode.rewards],
        terminations=[*ends, bool(episode.terminated)],
        truncations=[*ends, bool(episode.truncated or not episode.terminated)],
        # lists, not arrays: Minari 0.5's arrow storage cannot read back a 1-D array entry
        infos={k: np.asarray(v, dtype=np.float64).tolist() for k, v in episode.info.items()} or None,
    )


def _config_differences(a, b) -> list[str]:
    """The fields in which two env configs differ (``["<config>"]`` when they cannot be compared)."""
    if a is None and b is None:
        return []
    if not (dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b)) or type(a) is not type(b):
        return [] if a == b else ["<config>"]
    out = []
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        try:
            same = bool(np.all(x == y)) if isinstance(x, np.ndarray) or isinstance(y, np.ndarray) else x == y
        except (TypeError, ValueError):
            same = False
        if not same:
            out.append(f.name)
    return out


def _check_recoverable(env) -> None:
    """``ValueError`` unless the env's spec survives Minari's JSON (``recover_environment()`` makes the same
    config from it)."""
    import gymnasium as gym
    from gymnasium.envs.registration import EnvSpec

    try:
        text = env.spec.to_json()
    except (ValueError, TypeError) as e:
        raise ValueError(f"env overrides: Minari stores the env spec as JSON, and this one is not: {e}") from None
    again = gym.make(EnvSpec.from_json(text))
    try:
        diff = _config_differences(getattr(env.unwrapped, "config", None), getattr(again.unwrapped, "config", None))
    finally:
        again.close()
    if diff:
        raise ValueError(f"env overrides: the env made back from its JSON spec differs in {diff}; "
                         "recover_environment() would not make this env")


@dataclass
class RecordResult:
    """What :func:`record_dataset` wrote."""

    dataset_id: str
    episodes: int = 0  #: episodes written
    steps: int = 0
    interrupted: bool = False  #: stopped by Ctrl-C (or SIGTERM as Ctrl-C); the finished episodes are kept
    dataset: Any = None  #: the ``minari.MinariDataset`` (``None``: no episode finished)
    returns: dict[str, list[float]] = field(default_factory=dict)  #: policy label -> episode returns


def record_dataset(
    dataset_id: str,
    env_id: str,
    policies: Mapping[str, Any],
    episodes: int,
    seed: int = 0,
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
    progress: bool = True,
    metadata: dict | None = None,
    on_episode: Callable[[str, Any], None] | None = None,
) -> RecordResult:
    """Run each policy of ``policies`` (label -> policy, or factory ``env -> policy``) for ``episodes``
    episodes on seeds ``seed, seed + 1, ...`` (the same seeds for every policy) of ``gym.make(env_id,
    **env_kwargs)`` and write them, in policy then seed order, to the new Minari dataset ``dataset_id``.

    Every check comes first (the id, that no dataset of that id exists, that the env spec survives Minari's
    JSON, the policies built): a bad one raises ``ValueError`` before any episode runs. The dataset is
    created when the first episode ends and each episode is written whole as it ends, so Ctrl-C (a
    ``KeyboardInterrupt``) keeps the finished ones (``interrupted`` is set).

    Metadata: Minari's (``algorithm_name``: the labels; ``requirements``: this package's version; each
    episode's ``seed``), each episode's ``policy`` (its label), and under ``"clarity_gym"`` the package
    version, env id and overrides, policies, seeds, ``max_steps``, the number of episodes written, the status
    (``"running"``, ``"finished"``, ``"stopped"``, ``"failed"``: an error ended it) and ``metadata``.
    """
    import gymnasium as gym
    from ._progress import progress_bar

    import clarity_gym
    from clarity_gym._progress import bars_shown
    from clarity_gym._signals import held_signals
    from clarity_gym.evaluation import rollout

    minari = require_minari()
    check_dataset_id(dataset_id)
    _check_new(dataset_id, "dataset id")
    if not isinstance(policies, Mapping) or not policies:
        raise ValueError(f"policies must map labels to policies or factories env -> policy, got {policies!r}")
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    if int(seed) < 0:
        raise ValueError(f"seed must be >= 0, got {seed!r}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
    env_kwargs = dict(env_kwargs or {})
    seeds = list(range(int(seed), int(seed) + int(episodes)))
    labels = list(policies)
    result = RecordResult(dataset_id, returns={label: [] for label in labels})
    env = gym.make(env_id, **env_kwargs)
    try:
        _check_recoverable(env)
        built = {label: p if hasattr(p, "predict") else p(env) for label, p in policies.items()}
        info = {
            "version": clarity_gym.__version__, "env_id": env_id, "env_kwargs": env_kwargs, "policies": labels,
            "episodes_per_policy": len(seeds), "seeds": seeds, "max_steps": max_steps, **(metadata or {}),
        }
        horizon = env.spec.max_episode_steps or getattr(getattr(env.unwrapped, "config", None), "n_steps", None)
        per_run = min(x for x in (max_steps, horizon) if x) if (max_steps or horizon) else None
        bar = progress_bar(total=per_run * len(labels) * len(seeds) if per_run else None, unit="step",
                   disable=not bars_shown(progress), dynamic_ncols=True)
        dataset = None

        def write(label, episode, actions):
            nonlocal dataset
            buf = episode_buffer(episode, actions, env.observation_space, env.action_space, result.episodes)
            with held_signals():  # an episode is written whole, the counts with it
                if dataset is None:
                    with warnings.catch_warnings():  # Minari's notes on unset author, permalink, eval env
                        warnings.simplefilter("ignore", UserWarning)
                        dataset = minari.create_dataset_from_buffers(
                            dataset_id, [buf], env=env, algorithm_name=",".join(labels),
                            description=f"{len(seeds)} episodes per policy of {labels} on {env_id} (overrides "
                            f"{env_kwargs or '{}'}), seeds {seeds[0]}..{seeds[-1]}, by clarity-gym "
                            f"{clarity_gym.__version__}",
                            requirements=[f"clarity-gym=={clarity_gym.__version__}"],
                            data_format=DATA_FORMAT, jpeg_encoding=False)
                    result.dataset = dataset
                else:
                    dataset.update_dataset_from_buffer([buf])
                dataset.storage.update_episode_metadata([{"policy": label}], [result.episodes])
                result.episodes += 1
                result.steps += episode.steps
                result.returns[label].append(episode.episode_return)
                dataset.storage.update_metadata({METADATA_KEY: {**info, "episodes": result.episodes,
                                                                "status": "running"}})

        try:
            for label, policy in built.items():
                for s in seeds:
                    bar.set_postfix_str(f"{label} seed {s}")
                    actions: list = []
                    ep = rollout(policy, env, s, max_steps=max_steps, info="scalars", observations=True, bar=bar,
                                 callback=lambda obs, action: actions.append(np.array(action, copy=True)))
                    write(label, ep, actions)
                    if on_episode is not None:
                        on_episode(label, ep)
                    if per_run and ep.steps < per_run:  # ended early: keep the bar's total right
                        bar.update(per_run - ep.steps)
        except KeyboardInterrupt:
            result.interrupted = True
        except BaseException:  # the episodes written stay readable; the status says the run did not finish
            if dataset is not None:
                dataset.storage.update_metadata({METADATA_KEY: {**info, "episodes": result.episodes,
                                                                "status": "failed"}})
            raise
        finally:
            bar.close()
        if dataset is not None:
            with held_signals():
                dataset.storage.update_metadata({METADATA_KEY: {
                    **info, "episodes": result.episodes, "status": "stopped" if result.interrupted else "finished"}})
    finally:
        env.close()
    return result
