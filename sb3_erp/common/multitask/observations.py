"""Every task's observations onto one input layout: flattened, then zero-padded.

A BPNN feeds every module the selected task's observation through one static input layer (the
paper's), so the tasks' observations must share one vector layout. Tasks whose observations are
flat Boxes of different sizes are zero-padded: task ``k``'s values go to the first ``d_k`` inputs,
the rest are zero (tasks that already share a layout, e.g. the reachers, are left alone). Dict,
Tuple, Discrete, MultiDiscrete, MultiBinary and multi-dimensional non-image Box observations are
flattened first, the way ``gymnasium.spaces.flatten`` does (Box values in order, Discrete as
one-hot, Dict keys sorted, Tuple in order), which is also how SB3's preprocessing encodes them.
Image observations are refused: a shared MLP input over pixels is not what a BPNN is for.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

_FLATTENABLE = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Dict, spaces.Tuple)


def check_observation_space(space: spaces.Space, task: str) -> None:
    """Raise a ``TypeError`` naming ``task`` unless its observations can be flattened onto a vector.

    :param space: the task's observation space.
    :param task: how to name the task in the error.
    """
    if isinstance(space, spaces.Box) and is_image_space(space, check_channels=False):
        raise TypeError(
            f"task {task}: image observations {space} are not supported (a BPNN module is an MLP over one "
            "shared input layout); give the task vector observations, e.g. with a features wrapper of your own"
        )
    if isinstance(space, (spaces.Dict, spaces.Tuple)):
        for sub in space.spaces.values() if isinstance(space, spaces.Dict) else space.spaces:
            check_observation_space(sub, task)
        return
    if not isinstance(space, _FLATTENABLE):
        raise TypeError(
            f"task {task}: observation space {space} cannot be flattened; wrap the env so that it observes a Box "
            "(e.g. gymnasium.wrappers.FlattenObservation for a space gymnasium can flatten)"
        )


def needs_flattening(space: spaces.Space) -> bool:
    """Whether ``space`` is anything but a flat Box."""
    return not (isinstance(space, spaces.Box) and len(space.shape) == 1)


def flat_size(space: spaces.Space) -> int:
    """The length of ``space``'s observations once flattened (``gymnasium.spaces.flatdim``)."""
    return int(spaces.flatdim(space))


def flatten_batch(space: spaces.Space, obs: Any) -> np.ndarray:
    """A batch of observations of ``space`` (leading axis: envs) as rows of
    ``gymnasium.spaces.flatten`` (float64).

    :param space: the observation space of one env.
    :param obs: the batch, as a VecEnv returns it (dicts of arrays for Dict spaces, tuples for Tuple).
    """
    if isinstance(space, spaces.Box):
        array = np.asarray(obs, dtype=np.float64)
        return array.reshape(array.shape[0], -1)
    if isinstance(space, spaces.Discrete):
        index = np.asarray(obs, dtype=np.int64).reshape(-1) - space.start
        out = np.zeros((len(index), space.n))
        out[np.arange(len(index)), index] = 1.0
        return out
    if isinstance(space, spaces.MultiDiscrete):
        values = np.asarray(obs, dtype=np.int64).reshape(-1, space.nvec.size) - space.start.reshape(-1)
        parts = []
        for j, n in enumerate(space.nvec.reshape(-1)):
            one_hot = np.zeros((len(values), int(n)))
            one_hot[np.arange(len(values)), values[:, j]] = 1.0
            parts.append(one_hot)
        return np.concatenate(parts, axis=1)
    if isinstance(space, spaces.MultiBinary):
        array = np.asarray(obs, dtype=np.float64)
        return array.reshape(array.shape[0], -1)
    if isinstance(space, spaces.Dict):
        return np.concatenate([flatten_batch(sub, obs[key]) for key, sub in space.spaces.items()], axis=1)
    if isinstance(space, spaces.Tuple):
        return np.concatenate([flatten_batch(sub, part) for sub, part in zip(space.spaces, obs)], axis=1)
    raise TypeError(f"cannot flatten observations of {space}")


def is_batch(space: spaces.Space, obs: Any) -> bool:
    """Whether ``obs`` is a batch of observations of ``space`` (rather than one).

    :param space: the observation space.
    :param obs: one observation or a batch.
    """
    if isinstance(space, spaces.Dict):
        key, sub = next(iter(space.spaces.items()))
        return is_batch(sub, obs[key])
    if isinstance(space, spaces.Tuple):
        return is_batch(space.spaces[0], obs[0])
    shape = space.shape if space.shape is not None else ()
    return np.asarray(obs).ndim == len(shape) + 1


def to_batch(space: spaces.Space, obs: Any) -> Any:
    """One observation of ``space`` as a batch of one (batches are returned as they are)."""
    if is_batch(space, obs):
        return obs
    if isinstance(space, spaces.Dict):
        return {key: to_batch(sub, obs[key]) for key, sub in space.spaces.items()}
    if isinstance(space, spaces.Tuple):
        return tuple(to_batch(sub, part) for sub, part in zip(space.spaces, obs))
    return np.asarray(obs)[None]


class VecFlattenObservation(VecEnvWrapper):
    """A VecEnv's observations as flat float vectors (:func:`flatten_batch`).

    :param venv: the env.
    """

    def __init__(self, venv: VecEnv) -> None:
        self.source_space = venv.observation_space
        size = flat_size(self.source_space)
        super().__init__(venv, observation_space=spaces.Box(-np.inf, np.inf, (size,), dtype=np.float64))

    def _flatten(self, obs: Any) -> np.ndarray:
        return flatten_batch(self.source_space, obs)

    def reset(self) -> VecEnvObs:
        return self._flatten(self.venv.reset())

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            if "terminal_observation" in infos[i]:
                terminal = to_batch(self.source_space, infos[i]["terminal_observation"])
                infos[i]["terminal_observation"] = self._flatten(terminal)[0]
        return self._flatten(obs), rewards, dones, infos


class VecPadObservation(VecEnvWrapper):
    """A VecEnv's flat observations zero-padded to ``size`` values, the env's own first.

    :param venv: an env with flat Box observations of at most ``size`` values.
    :param size: the shared input size.
    """

    def __init__(self, venv: VecEnv, size: int) -> None:
        own = venv.observation_space.shape[0]  # type: ignore[index]
        if own > size:
            raise ValueError(f"cannot pad {own} observation values onto {size}")
        self.own = own
        self.size = size
        dtype = venv.observation_space.dtype
        super().__init__(venv, observation_space=spaces.Box(-np.inf, np.inf, (size,), dtype=dtype))

    def _pad(self, obs: np.ndarray) -> np.ndarray:
        out = np.zeros((obs.shape[0], self.size), dtype=obs.dtype)
        out[:, : self.own] = obs
        return out

    def reset(self) -> VecEnvObs:
        return self._pad(np.asarray(self.venv.reset()))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            if "terminal_observation" in infos[i]:
                infos[i]["terminal_observation"] = self._pad(np.asarray(infos[i]["terminal_observation"])[None])[0]
        return self._pad(np.asarray(obs)), rewards, dones, infos


def input_layout(task_names: Sequence[str], observation_spaces: Sequence[spaces.Space]) -> dict[str, tuple[int, int]] | None:
    """Where each task's flattened observation sits in the shared input, ``{task: (start, stop)}``,
    or ``None`` when the tasks already share one layout (same flat Box shape: nothing is done).

    :param task_names: the tasks.
    :param observation_spaces: their observation spaces, in order.
    """
    if all(not needs_flattening(s) for s in observation_spaces) and len({s.shape for s in observation_spaces}) <= 1:
        return None
    return {name: (0, flat_size(space)) for name, space in zip(task_names, observation_spaces)}


def to_input(space: spaces.Space, obs: Any, size: int | None) -> np.ndarray:
    """Raw observations of a task (one or a batch) as rows of the shared input: flattened and
    zero-padded to ``size`` (``None``: the task's layout is the input's, nothing is done).

    :param space: the task's own observation space.
    :param obs: its raw observations.
    :param size: the shared input size, or ``None``.
    """
    if size is None:
        return obs
    batch = flatten_batch(space, to_batch(space, obs)) if needs_flattening(space) else np.asarray(to_batch(space, obs))
    out = np.zeros((batch.shape[0], size), dtype=batch.dtype)
    out[:, : batch.shape[1]] = batch
    return out if is_batch(space, obs) else out[0]


class VecTaskId(VecEnvWrapper):
    """A one-hot task id appended to a VecEnv's flat observations (garage's ``add-onehot``,
    Meta-World's ``use_one_hot``), for policies shared by every task.

    The model puts it after the task's normalisation, so the id reaches the policy as exact
    zeros and ones.

    :param venv: an env with flat Box observations.
    :param task: the task's index.
    :param n_tasks: the number of tasks.
    """

    def __init__(self, venv: VecEnv, task: int, n_tasks: int) -> None:
        self.task, self.n_tasks = task, n_tasks
        size = venv.observation_space.shape[0] + n_tasks  # type: ignore[index]
        super().__init__(venv, observation_space=spaces.Box(-np.inf, np.inf, (size,), dtype=venv.observation_space.dtype))

    def _append(self, obs: np.ndarray) -> np.ndarray:
        one_hot = np.zeros((obs.shape[0], self.n_tasks), dtype=obs.dtype)
        one_hot[:, self.task] = 1
        return np.concatenate([obs, one_hot], axis=1)

    def reset(self) -> VecEnvObs:
        return self._append(np.asarray(self.venv.reset()))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            if "terminal_observation" in infos[i]:
                infos[i]["terminal_observation"] = self._append(np.asarray(infos[i]["terminal_observation"])[None])[0]
        return self._append(np.asarray(obs)), rewards, dones, infos
