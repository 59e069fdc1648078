"""Adding a task to a trained model (lifelong learning): what :meth:`sb3_erp.MultiTaskPPO.add_task` does.

The new task gets a module of its own in the actor and the critic (a progressive network's new
column, :mod:`sb3_erp.common.policies.progressive`), with laterals from every existing module that train
with it; the existing modules, their Adam state and their tasks' envs, normalisation and history
stay as they were, so every existing task acts and values exactly as before. ``learn()`` then
continues the model's schedule: a jumpstart of the new task alone, then the main loop over all
tasks with the model's task selection, or (``alone=True``) the new task alone for good, the
progressive-network protocol.
"""

from __future__ import annotations

import copy
import warnings
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_normalize

from sb3_erp.common.multitask.observations import VecFlattenObservation, VecPadObservation, input_layout
from sb3_erp.common.multitask.vec_env import FastRunningMeanStd, VecCheckFinite, VecEpisodeReturn
from sb3_erp.envs import TASK_SEED_STRIDE
from sb3_erp.mt_ppo.task_envs import as_vec_env, below_model_wrappers, check_task_spaces, task_name, wrap_task_env
from sb3_erp.mt_ppo.task_state import TaskSlot, task_buffer


def add_task(
    model: Any,
    env: VecEnv | str,
    name: str | None = None,
    jumpstart_iterations: int | None = None,
    alone: bool = False,
    backward_transfer: bool = False,
) -> int:
    """``model.add_task`` (see :meth:`~sb3_erp.MultiTaskPPO.add_task`)."""
    from sb3_erp.common.policies.bpnn_policy import BPNNPolicy

    policy = model.policy
    if not isinstance(policy, BPNNPolicy):
        raise TypeError(
            "add_task needs a policy of per-task modules (BPNNPolicy or IndependentMlpPolicy), "
            f"not {type(policy).__name__}: an MTPPO network's input and output are fixed by its task set"
        )
    if not model._task_envs:
        raise RuntimeError(
            "this model was loaded without envs: load it with its tasks' envs to add one (MultiTaskPPO.load(path, envs=[...]))"
        )
    if model.iteration < model._jumpstart_end():
        raise RuntimeError(
            f"the model is inside a jumpstart (iteration {model.iteration} of {model._jumpstart_end()}): "
            "train it past the jumpstart before adding a task"
        )
    k = model.n_tasks
    first = model._task_envs[0]
    seed = None if model.seed is None else model.seed + k * TASK_SEED_STRIDE
    user_env = as_vec_env(env, first.num_envs, seed)
    name = task_name(user_env, k) if name is None else str(name)
    if name in model.task_names:
        raise ValueError(f"a task named {name!r} is already in the model ({model.task_names}): give add_task another name")
    check_task_spaces([user_env], [name])
    jumpstart = model.jumpstart_iterations if jumpstart_iterations is None else int(jumpstart_iterations)
    if jumpstart < 0:
        raise ValueError(f"jumpstart_iterations must be >= 0, got {jumpstart}")

    names = [*model.task_names, name]
    observation_spaces = [*model.task_observation_spaces, user_env.observation_space]
    layout = input_layout(names, observation_spaces)
    size = None if layout is None else max(stop for _, stop in layout.values())
    current = model.policy.features_dim
    if size is not None and size > current:
        # Larger observations: the input grows at its end, every existing task is padded
        # onto it (its modules keep reading their own first entries).
        _grow_input(model, size)
    elif size is not None and model.observation_layout is None:
        # The existing tasks filled the input; the new one is padded onto it.
        size = current
    wrapped = wrap_task_env(
        user_env,
        name,
        size,
        model.normalize,
        model.normalize_kwargs,
        model.gamma,
        None,
    )
    if wrapped.observation_space.shape != model.observation_space.shape:
        raise ValueError(
            f"task {name!r}: its input {wrapped.observation_space.shape} is not the model's {model.observation_space.shape}"
        )
    if model.batched_evaluation:
        # A grown network runs SB3's own rollouts (the fused path stacks the modules as built).
        warnings.warn(
            "add_task turns batched_evaluation off: a grown network evaluates its tasks one after the other "
            "(docs/LIFELONG.md, Limits)",
            stacklevel=3,
        )
        model.batched_evaluation = False

    model.policy = policy.with_task(
        wrapped.action_space, input_size=wrapped.observation_space.shape[0], backward=backward_transfer
    )
    model.policy_kwargs = {**model.policy_kwargs, "growth": model.policy.growth}
    model.task_names = names
    model.task_observation_spaces = observation_spaces
    model.observation_layout = layout if layout is None else {n: layout[n] for n in names}
    model._raw_envs.append(below_model_wrappers(user_env))
    model._task_envs.append(wrapped)
    model.task_action_spaces = [*model.task_action_spaces, wrapped.action_space]
    model._slots.append(TaskSlot(env=wrapped, rollout_buffer=task_buffer(model, wrapped)))
    model.history = [record.with_tasks(k + 1) for record in model.history]
    model.task_additions = [
        *model.task_additions,
        {"task": k, "start": model.iteration, "jumpstart": jumpstart, "alone": bool(alone)},
    ]
    model._backend = None
    return k


def _grow_input(model: Any, size: int) -> None:
    """Pad every existing task onto an input of ``size`` values: its env wrapped anew above
    the user's env, its normalisation statistics grown (the new entries are always zero, so
    they normalise to zero), its last observations padded, its buffer made for the new size."""
    for k, (env, slot) in enumerate(zip(model._task_envs, model._slots)):
        below, model_normalizer = _user_env(env)
        grown = wrap_task_env(
            below,
            model.task_names[k],
            size,
            model.normalize,
            model.normalize_kwargs,
            model.gamma,
            None,
        )
        if model_normalizer is not None:
            normalizer = unwrap_vec_normalize(grown)
            assert normalizer is not None and normalizer is not model_normalizer
            normalizer.obs_rms = _grown_statistics(model_normalizer.obs_rms, size)
            normalizer.ret_rms = copy.deepcopy(model_normalizer.ret_rms)
            normalizer.returns = model_normalizer.returns.copy()
            normalizer.training = model_normalizer.training
        if isinstance(env, VecEpisodeReturn) and isinstance(grown, VecEpisodeReturn):
            grown._sums[:] = env._sums
        if slot.last_obs is not None:
            padded = np.zeros((slot.last_obs.shape[0], size), dtype=slot.last_obs.dtype)
            padded[:, : slot.last_obs.shape[1]] = slot.last_obs
            slot.last_obs = padded
        model._task_envs[k] = slot.env = grown
    model.observation_space = model._task_envs[0].observation_space
    model.task_observation_space = model.observation_space
    for slot in model._slots:
        slot.rollout_buffer = task_buffer(model, slot.env)
    model.rollout_buffer = model._slots[0].rollout_buffer


def _user_env(env: VecEnv) -> tuple[VecEnv, VecNormalize | None]:
    """A task's env as the user gave it (below the model's padding and finite check), and the
    normaliser the model added above it (``None`` if it added none)."""
    model_normalizer = None
    while not isinstance(env, VecCheckFinite):
        if isinstance(env, VecNormalize):
            model_normalizer = env
        env = env.venv  # type: ignore[attr-defined]
    env = env.venv
    while isinstance(env, (VecPadObservation, VecFlattenObservation)):
        env = env.venv
    return env, model_normalizer


def _grown_statistics(rms: RunningMeanStd, size: int) -> RunningMeanStd:
    """``rms`` for ``size`` entries: its own first, then mean 0 and variance 1 (entries that stay
    zero; a zero normalises to zero whatever their variance becomes)."""
    grown = RunningMeanStd(shape=(size,))
    own = rms.mean.shape[0]
    grown.mean[:own], grown.var[:own], grown.count = rms.mean, rms.var, rms.count
    return FastRunningMeanStd.like(grown)
