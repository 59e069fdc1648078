"""Saving and loading a multi-task model: SB3 model archives (``save``/``load``, with or without
envs) and run checkpoints (``save_checkpoint``/``load_checkpoint``), each holding the attributes
SB3 saves, the state dicts and the run state (history, every task's normalisation, random
states, where the envs stand). The functions behind
:class:`~sb3_erp.mt_ppo.base.MultiTaskPPOBase`'s methods of those names."""

from __future__ import annotations

import pathlib
import pickle
import random
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_normalize

from sb3_erp.common.checkpoint import (
    CheckpointError,
    check_model_file,
    read_checkpoint,
    to_arrays,
    to_tensors,
    write_checkpoint,
)
from sb3_erp.common.multitask.normalization import SETTINGS, NormalizationStatistics
from sb3_erp.common.multitask.record import IterationRecord
from sb3_erp.common.multitask.vec_env import VecEpisodeReturn, fast_statistics, get_env_state, set_env_state
from sb3_erp.mt_ppo.task_set import SAVED_KEYS, TaskSet

#: The algorithm that saved a model, by whether its policy takes a task id (True: MTPPO); each
#: algorithm registers itself, and ``MultiTaskPPOBase.load`` builds the one a file names.
ALGORITHMS: dict[bool, type] = {}

#: Saved attributes a model loaded onto envs takes from the envs (after checking them).
_FROM_ENVS = (*SAVED_KEYS, "observation_space", "action_space", "n_envs")

#: The key of every task's normalisation statistics in ``get_parameters``.
NORMALIZATION_PARAMETERS = "task_normalization"


def saved_algorithm(policy_class: type) -> type:
    """The algorithm that saved a model of ``policy_class`` (:data:`ALGORITHMS`)."""
    return ALGORITHMS[bool(getattr(policy_class, "task_id_inputs", False))]


def without_normalization(params: dict[str, Any]) -> dict[str, Any]:
    """``params`` less the normalisation statistics ``get_parameters`` adds."""
    return {key: value for key, value in params.items() if key != NORMALIZATION_PARAMETERS}


def with_normalization(model: Any, params: dict[str, dict]) -> dict[str, dict]:
    """SB3's ``get_parameters`` of ``model`` and every task's normalisation statistics under
    ``"task_normalization"`` (float64 tensors ``"{task}.obs_mean"``, ``"{task}.obs_var"``,
    ``"{task}.obs_count"`` and the same of ``ret``)."""
    stats: dict[str, th.Tensor] = {}
    for k in range(model.n_tasks):
        normalizer = model.task_normalization(k)
        if normalizer is None:
            continue
        for name, rms in (("obs", normalizer.obs_rms), ("ret", normalizer.ret_rms)):
            stats[f"{k}.{name}_mean"] = th.as_tensor(np.array(rms.mean, dtype=np.float64))
            stats[f"{k}.{name}_var"] = th.as_tensor(np.array(rms.var, dtype=np.float64))
            stats[f"{k}.{name}_count"] = th.tensor(float(rms.count), dtype=th.float64)
    if stats:
        params[NORMALIZATION_PARAMETERS] = stats
    return params


def parameters_of(load_path_or_dict: str | dict[str, Any], device: th.device | str) -> dict[str, Any]:
    """The parameters ``set_parameters`` is given: a dict, or a saved model's."""
    if isinstance(load_path_or_dict, dict):
        return dict(load_path_or_dict)
    _, params, _ = load_from_zip_file(load_path_or_dict, device=device, load_data=False)
    return dict(params)


def set_normalization(model: Any, stats: dict[str, Any]) -> None:
    """Every task's normalisation statistics from :func:`with_normalization`'s tensors."""
    for k in range(model.n_tasks):
        normalizer = model.task_normalization(k)
        given = f"{k}.obs_mean" in stats
        if (normalizer is None) != (not given):
            raise ValueError(
                f"task {k} ({model.task_names[k]}): the parameters {'hold' if given else 'lack'} normalisation "
                f"statistics and this model {'does not normalise' if normalizer is None else 'normalises'} it"
            )
        if normalizer is None:
            continue
        for name in ("obs", "ret"):
            rms = getattr(normalizer, f"{name}_rms")
            mean = np.asarray(stats[f"{k}.{name}_mean"], dtype=np.float64)
            if np.shape(mean) != np.shape(rms.mean):
                raise ValueError(
                    f"task {k} ({model.task_names[k]}): {name} statistics of shape {np.shape(mean)}, "
                    f"the model's are {np.shape(rms.mean)}"
                )
            var = np.asarray(stats[f"{k}.{name}_var"], dtype=np.float64)
            # Scalar statistics (the returns') as the np.float64 SB3 keeps them.
            rms.mean, rms.var = (x.copy() if x.ndim else x[()] for x in (mean, var))
            rms.count = float(stats[f"{k}.{name}_count"])


def pickled_run_state(model: Any) -> bytes:
    """:func:`run_state` as the one blob ``save`` writes: SB3 writes every attribute as indented
    JSON (plus the repr of every array in it), which made a save's cost grow with the history."""
    return pickle.dumps(run_state(model), protocol=pickle.HIGHEST_PROTOCOL)


def run_state(model: Any) -> dict[str, Any]:
    """What a save holds beyond SB3's attributes and state dicts: the history, every task's
    normalisation statistics, the global random states and where every task's envs stand."""
    task_normalization: list[dict[str, Any] | None] = []
    for k in range(model.n_tasks):
        n = model.task_normalization(k)
        state = None if n is None else {"obs_rms": n.obs_rms, "ret_rms": n.ret_rms, **{s: getattr(n, s) for s in SETTINGS}}
        if state is not None and isinstance(n, VecNormalize):
            state["returns"] = n.returns.copy()
        task_normalization.append(state)
    global_rng_state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": th.get_rng_state()}
    envs_state = None
    tasks = model.tasks
    if tasks.envs:  # loaded without envs: nothing stands anywhere
        # Where every task's envs stand, so that a checkpoint continues exactly (see ``load``).
        envs_state = {
            "last_obs": [slot.last_obs for slot in tasks.slots],
            "last_episode_starts": [slot.last_episode_starts for slot in tasks.slots],
            "episode_sums": [env._sums.copy() if isinstance(env, VecEpisodeReturn) else None for env in tasks.envs],
            "envs": [get_env_state(env) for env in tasks.envs],
        }
    return {
        "history": model.history,
        "task_normalization": task_normalization,
        "global_rng_state": global_rng_state,
        "task_envs_state": envs_state,
    }


def save_checkpoint(model: Any, path: str | pathlib.Path) -> None:
    """``model.save_checkpoint(path)``: what ``save`` writes as one checksummed pickle, atomically."""
    state_dicts, torch_variables = model._get_torch_save_params()
    if torch_variables:
        raise NotImplementedError(f"checkpoints do not hold torch variables {torch_variables}")
    # The attributes BaseAlgorithm.save writes to its "data" member, with the same exclusions.
    excluded = set(model._excluded_save_params()) | {name.split(".")[0] for name in state_dicts}
    write_checkpoint(
        path,
        {
            "data": {
                **{key: value for key, value in model.__dict__.items() if key not in excluded},
                **model.tasks.saved_attributes(),
            },
            "params": to_arrays(model.get_parameters()),
            "run_state": run_state(model),
        },
    )


def read_model(
    path: Any, device: th.device | str, custom_objects: dict[str, Any] | None, print_system_info: bool
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """A saved model's attributes, state dicts and run state."""
    if not hasattr(path, "read"):
        check_model_file(path if str(path).endswith(".zip") or pathlib.Path(path).exists() else f"{path}.zip")
    data, params, _ = load_from_zip_file(
        path, device=device, custom_objects=custom_objects, print_system_info=print_system_info
    )
    if data is None or params is None or "task_action_spaces" not in data:
        raise CheckpointError(f"{path} is not a MultiTaskPPO model file")
    if "_run_state" in data:
        state = pickle.loads(data.pop("_run_state"))
    else:  # files saved before the run state was one blob
        state = {
            "history": data.pop("history", []),
            "task_normalization": data.pop("_task_normalization"),
            "global_rng_state": data.pop("_global_rng_state"),
            "task_envs_state": data.pop("_task_envs_state", None),
        }
    return data, params, state


def read_run_checkpoint(path: str | pathlib.Path) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """A run checkpoint's attributes, state dicts and run state."""
    state = read_checkpoint(path)
    if not {"data", "params", "run_state"} <= state.keys() or "task_action_spaces" not in state["data"]:
        raise CheckpointError(f"{path}: not a MultiTaskPPO checkpoint")
    return state["data"], to_tensors(state["params"]), state["run_state"]


def restore(
    cls: Any,
    path: Any,
    data: dict[str, Any],
    params: dict[str, Any],
    state: dict[str, Any],
    envs: Sequence[VecEnv | str] | VecEnv | str | None,
    device: th.device | str,
    restore_rng: bool,
    restore_envs: bool,
    kwargs: dict[str, Any],
) -> Any:
    """A model of class ``cls`` on ``envs`` from saved attributes, state dicts and run state (see ``load``)."""
    if envs is None:
        return _restore_without_envs(cls, data, params, state, device, kwargs)
    saved_spaces = data["task_action_spaces"]
    if isinstance(envs, (VecEnv, str)):
        if len(saved_spaces) != 1:
            raise TypeError(
                f"{path} holds {len(saved_spaces)} tasks ({data.get('task_names')}): load it with one env per task, "
                "in this order, as a list: MultiTaskPPO.load(path, envs=[...])"
            )
        envs = [envs]
    kwargs = dict(kwargs)
    model = cls(
        policy=data["policy_class"],
        envs=envs,
        # Env ids become as many copies as at training (the active task's count was saved).
        n_envs=kwargs.pop("n_envs", data.get("n_envs", 8)),
        normalize=data["normalize"],
        normalize_kwargs=data["normalize_kwargs"],
        gamma=data["gamma"],
        n_steps=data["n_steps"],
        batch_size=data["batch_size"],
        # The saved names (an added task's may not be its env's id), if they fit the envs.
        task_names=data["task_names"] if len(data.get("task_names") or []) == len(envs) else None,
        device=device,
        _init_setup_model=False,
    )
    if model.n_tasks != len(saved_spaces):
        raise ValueError(f"{path} was saved with {len(saved_spaces)} tasks, got {model.n_tasks} envs")
    for k, (saved, env) in enumerate(zip(saved_spaces, model.task_envs)):
        if saved != env.action_space:
            raise ValueError(f"task {k}: saved action space {saved}, env has {env.action_space}")
    if data["task_observation_space"].shape != model.task_observation_space.shape:
        raise ValueError(
            f"saved observation shape {data['task_observation_space'].shape}, envs have {model.task_observation_space.shape}"
        )
    envs_state = state["task_envs_state"]
    if restore_envs and envs_state is None:
        raise ValueError(f"{path} holds no env state to restore")
    for k, (saved, space) in enumerate(zip(data.get("task_observation_spaces", []), model.task_observation_spaces)):
        if saved != space:
            raise ValueError(f"task {k} ({model.task_names[k]}): saved observation space {saved}, env has {space}")
    if "episode_info_keys" in data:
        model.tasks.info_keys = list(data["episode_info_keys"])
    # The task set is the envs' (checked against the saved one above); SB3's spaces are task 0's.
    kept = {key: value for key, value in data.items() if key not in _FROM_ENVS}
    model.__dict__.update(kept)
    model.history = [IterationRecord.from_mapping(r) for r in state["history"]]
    model.__dict__.update(kwargs)
    task_rng = model.task_rng  # _setup_model reseeds everything from the seed: keep the saved state
    model._setup_model()
    model.task_rng = task_rng
    # The normalisation comes from the run state (with its settings), below.
    model.set_parameters(without_normalization(params), exact_match=True, device=device)
    _restore_task_state(model, state["task_normalization"], envs_state if restore_envs else None)
    if restore_rng:
        global_rng_state = state["global_rng_state"]
        random.setstate(global_rng_state["python"])
        np.random.set_state(global_rng_state["numpy"])
        th.set_rng_state(global_rng_state["torch"])
    return model


def _restore_without_envs(
    cls: Any, data: dict[str, Any], params: dict[str, Any], state: dict[str, Any], device: th.device | str, kwargs: dict
) -> Any:
    """A model for inference from saved attributes: no envs, every task's statistics detached."""
    model = cls(policy=data["policy_class"], envs=None, device=device, _init_setup_model=False)
    model.__dict__.update({key: value for key, value in data.items() if key not in SAVED_KEYS})
    model.history = [IterationRecord.from_mapping(r) for r in state["history"]]
    model.__dict__.update(kwargs)
    defaults = {"gamma": model.gamma, **model.normalize_kwargs}
    detached = [
        None
        if stats is None
        else NormalizationStatistics(
            stats["obs_rms"],
            stats["ret_rms"],
            # Files of earlier versions hold the statistics only: the settings are the model's.
            **{s: stats[s] if s in stats else defaults[s] for s in SETTINGS if s in stats or s in defaults},
        )
        for stats in state["task_normalization"]
    ]
    model.tasks = TaskSet.detached(data, detached)
    # No training loop to continue: the policy is built on task 0 (predict names its task).
    model.action_space = model.task_action_spaces[0]
    model._setup_model()
    # The normalisation is the detached statistics above.
    model.set_parameters(without_normalization(params), exact_match=True, device=device)
    return model


def _restore_task_state(model: Any, task_normalization: list[Any], envs_state: dict[str, Any] | None) -> None:
    """Per-task normalisation statistics and, given ``envs_state``, where the envs stood."""
    for env, stats in zip(model.tasks.envs, task_normalization):
        normalizer = unwrap_vec_normalize(env)
        if (normalizer is None) != (stats is None):
            raise ValueError("normalisation of the envs does not match the saved model's")
        if normalizer is not None:
            normalizer.obs_rms, normalizer.ret_rms = stats["obs_rms"], stats["ret_rms"]
            fast_statistics(normalizer)
            if envs_state is not None:
                normalizer.returns = stats["returns"].copy()
    for slot in model.tasks.slots:
        slot.last_obs = None
    if envs_state is None:
        return
    for k, (env, slot) in enumerate(zip(model.tasks.envs, model.tasks.slots)):
        if envs_state["envs"][k] is None:
            # An env that cannot save its state (any but a BatchedVecEnv) starts its episodes
            # afresh: reset when training starts, so the run continues, though not bit for bit.
            slot.last_obs = None
            continue
        set_env_state(env, envs_state["envs"][k])
        if isinstance(env, VecEpisodeReturn) and envs_state["episode_sums"][k] is not None:
            env._sums[:] = envs_state["episode_sums"][k]
        slot.last_obs = envs_state["last_obs"][k]
        slot.last_episode_starts = envs_state["last_episode_starts"][k]
