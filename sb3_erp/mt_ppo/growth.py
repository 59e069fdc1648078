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

import warnings
from typing import Any

from stable_baselines3.common.vec_env import VecEnv

from sb3_erp.envs import TASK_SEED_STRIDE
from sb3_erp.mt_ppo.checks import check_batch_size, short_minibatch_message
from sb3_erp.mt_ppo.task_envs import as_vec_env, check_task_spaces, task_name
from sb3_erp.mt_ppo.task_state import task_buffer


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
    if not model.tasks.envs:
        raise RuntimeError(
            "this model was loaded without envs: load it with its tasks' envs to add one (MultiTaskPPO.load(path, envs=[...]))"
        )
    if model.iteration < model._jumpstart_end():
        raise RuntimeError(
            f"the model is inside a jumpstart (iteration {model.iteration} of {model._jumpstart_end()}): "
            "train it past the jumpstart before adding a task"
        )
    k = model.n_tasks
    first = model.tasks.envs[0]
    seed = None if model.seed is None else model.seed + k * TASK_SEED_STRIDE
    user_env = as_vec_env(env, first.num_envs, seed)
    name = task_name(user_env, k) if name is None else str(name)
    if name in model.task_names:
        raise ValueError(f"a task named {name!r} is already in the model ({model.task_names}): give add_task another name")
    check_task_spaces([user_env], [name])
    # A VecEnv of its own may have other copies than the first task's.
    check_batch_size(model.batch_size, model.n_steps, [user_env.num_envs], False, [name])
    jumpstart = model.jumpstart_iterations if jumpstart_iterations is None else int(jumpstart_iterations)
    if jumpstart < 0:
        raise ValueError(f"jumpstart_iterations must be >= 0, got {jumpstart}")

    model.tasks.add(user_env, name, policy.features_dim, model._wrap, lambda e, space: task_buffer(model, e, space))
    if model.tasks.input_space.shape != model.observation_space.shape:  # the input grew
        model.observation_space = model.tasks.input_space
        model.rollout_buffer = model.tasks.slots[0].rollout_buffer
    if model.batched_evaluation:
        # A grown network runs SB3's own rollouts (the fused path stacks the modules as built).
        warnings.warn(
            "add_task turns batched_evaluation off: a grown network evaluates its tasks one after the other "
            "(docs/LIFELONG.md, Limits)",
            stacklevel=3,
        )
        model.batched_evaluation = False
    wrapped = model.tasks.envs[k]
    model.policy = policy.with_task(
        wrapped.action_space, input_size=wrapped.observation_space.shape[0], backward=backward_transfer
    )
    model.policy_kwargs = {**model.policy_kwargs, "growth": model.policy.growth}
    model.history = [record.with_tasks(k + 1) for record in model.history]
    model.task_additions = [
        *model.task_additions,
        {"task": k, "start": model.iteration, "jumpstart": jumpstart, "alone": bool(alone)},
    ]
    model._backend = None
    sampling = model.update_options.minibatch_sampling
    if message := short_minibatch_message(model.batch_size, model.n_steps, [user_env.num_envs], [name], False, sampling):
        warnings.warn(message, UserWarning, stacklevel=3)
    return k
