"""MTPPO: one network for every task, a one-hot task id in its input, and at every iteration a
rollout of every task, then one PPO update on the union of their buffers (garage's and
Meta-World's multi-task PPO baseline)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.vec_env import VecEnv

from sb3_erp.common.policies.shared_policy import SharedMlpPolicy
from sb3_erp.mt_ppo.base import MultiTaskPPOBase
from sb3_erp.mt_ppo.fused import shared_update as fused_shared
from sb3_erp.mt_ppo.persistence import ALGORITHMS
from sb3_erp.mt_ppo.ppo_update import TaskRollout
from sb3_erp.mt_ppo.record import MAIN, IterationRecord, new_record


class MTPPO(MultiTaskPPOBase):
    """Multi-task PPO with one shared network (:class:`~sb3_erp.common.policies.shared_policy.SharedMlpPolicy`:
    the task's observation and a one-hot task id in, every task's action columns out).

    An *iteration* is a rollout of ``n_steps`` x ``n_envs`` transitions on every task, in task
    order, then one PPO update on all of them: the buffers are joined, so minibatches mix tasks
    (``minibatch_sampling="stratified"`` gives every minibatch each task's share). There is no
    jumpstart and no task choice; a :class:`~sb3_erp.TaskSelectionCallback` passed to ``learn``
    (an :class:`~sb3_erp.ERPCallback` by default) only adds its signal to the records.

    Every call that concerns one task takes it as an argument, as :class:`~sb3_erp.MultiTaskPPO`'s:
    ``predict(obs, task=...)``, ``task_policy(task)``; ``load(path)`` without envs predicts for
    every task.

    :param policy: ``"SharedMlpPolicy"`` or a subclass of it.
    :param envs: one environment per task: a VecEnv, or a gymnasium id made into ``n_envs`` copies.
    :param normalize: wrap every task in its own ``VecNormalize`` (Meta-World+'s MTPPO does not:
        ``normalize=False`` there).
    :param normalize_kwargs: keyword arguments of ``VecNormalize`` (``gamma`` defaults to ``gamma``).
    :param fused: the fused numpy rollouts and joint update where the policy allows them
        (:mod:`sb3_erp.mt_ppo.fused.shared_update`); ``False`` always uses SB3's.
    :param task_names: names used in the logs; default from the env ids.
    :param episode_info_keys: step-info keys averaged over each iteration's episodes.
    :param n_envs: copies per task when ``envs`` holds ids.
    :param learning_rate: see :class:`~stable_baselines3.PPO`.
    :param n_steps: steps per env per rollout.
    :param batch_size: minibatch size of the joint update, at most the joint rollout (``n_steps`` x every task's envs).
    :param n_epochs: epochs per update.
    :param gamma: discount factor.
    :param gae_lambda: GAE lambda.
    :param clip_range: PPO clip range.
    :param ent_coef: entropy coefficient.
    :param vf_coef: value loss coefficient.
    :param max_grad_norm: gradient clipping norm.
    :param normalize_advantage: advantages normalised per minibatch.
    :param clip_range_vf: SB3's value clipping.
    :param value_clip_loss: ``"sb3"`` or ``"max"`` (see :mod:`sb3_erp.mt_ppo.ppo_update`).
    :param advantage_normalization: ``"minibatch"`` or ``"task"`` (each task's samples of a
        minibatch standardised apart, TOPPO's).
    :param recompute_advantages: GAE recomputed with the current critic before each epoch after the first.
    :param minibatch_sampling: ``"mixed"`` (SB3's permutation) or ``"stratified"`` (TOPPO's).
    :param policy_kwargs: keyword arguments of the policy (``action_spaces`` is filled in).
    :param seed: seed of python, numpy, torch and env ``j`` of task ``k`` (``seed + k * TASK_SEED_STRIDE + j``).
    :param ppo_kwargs: any other :class:`~stable_baselines3.PPO` argument.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"SharedMlpPolicy": SharedMlpPolicy}
    shared: ClassVar[bool] = True
    policy: SharedMlpPolicy

    def __init__(
        self,
        policy: str | type[SharedMlpPolicy],
        envs: Sequence[VecEnv | str],
        normalize: bool = True,
        normalize_kwargs: dict[str, Any] | None = None,
        fused: bool = True,
        task_names: Sequence[str] | None = None,
        episode_info_keys: Sequence[str] | None = None,
        n_envs: int = 1,
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 2048,
        batch_size: int = 64,
        n_epochs: int = 10,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_range: float | Schedule = 0.2,
        ent_coef: float = 0.0,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        normalize_advantage: bool = True,
        clip_range_vf: float | Schedule | None = None,
        value_clip_loss: str = "sb3",
        advantage_normalization: str = "minibatch",
        recompute_advantages: bool = False,
        minibatch_sampling: str = "mixed",
        policy_kwargs: Mapping[str, Any] | None = None,
        seed: int | None = None,
        _init_setup_model: bool = True,
        **ppo_kwargs: Any,
    ) -> None:
        policy_class = self.policy_aliases.get(policy, policy) if isinstance(policy, str) else policy
        if not getattr(policy_class, "task_id_inputs", False):
            raise TypeError(
                f"MTPPO trains one shared network with a task id input (SharedMlpPolicy), not {policy!r}: "
                "per-task modules are sb3_erp.MultiTaskPPO's"
            )
        #: The jumpstart's length, for the callbacks and reports that read it: MTPPO has none.
        self.jumpstart_iterations = 0
        super().__init__(
            policy,
            envs,
            normalize=normalize,
            normalize_kwargs=normalize_kwargs,
            fused=fused,
            task_names=task_names,
            episode_info_keys=episode_info_keys,
            n_envs=n_envs,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            normalize_advantage=normalize_advantage,
            clip_range_vf=clip_range_vf,
            value_clip_loss=value_clip_loss,
            advantage_normalization=advantage_normalization,
            recompute_advantages=recompute_advantages,
            minibatch_sampling=minibatch_sampling,
            policy_kwargs=policy_kwargs,
            seed=seed,
            _init_setup_model=_init_setup_model,
            **ppo_kwargs,
        )

    def _fused_unsupported_reason(self) -> str | None:
        return fused_shared.unsupported_reason(self)

    def _run_iteration(self, callback: BaseCallback) -> IterationRecord | None:
        """MTPPO's iteration: a rollout of every task, then one PPO update on all of them."""
        self._requested_task = None
        stats: list[dict[str, float | None] | None] = [None] * self.n_tasks
        for task in range(self.n_tasks):
            stats[task] = self._rollout(task, callback)
            if stats[task] is None:
                return None
        self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
        self.train()
        self.iteration += 1
        return new_record(self, MAIN, None, stats)  # task None: every task

    def train(self) -> None:
        """One PPO update (SB3's ``PPO.train``, fused or the options' update) on the union of
        every task's rollout buffer.

        The buffers are concatenated into one, actions padded to the widest task's (the policy
        reads each sample's own columns, routed by its one-hot task id), so minibatches mix tasks.
        """
        if self._needs_options_update():
            self._options_update(
                [TaskRollout(k, s.rollout_buffer, s.last_obs, s.last_episode_starts) for k, s in enumerate(self.tasks.slots)]  # type: ignore[arg-type]
            )
            return
        buffers = [slot.rollout_buffer for slot in self.tasks.slots]
        width = max(get_action_dim(space) for space in self.task_action_spaces)
        rows = sum(b.buffer_size * b.n_envs for b in buffers)
        padded = spaces.Box(-np.inf, np.inf, (width,), dtype=np.float32)
        joint = RolloutBuffer(
            rows, self.observation_space, padded, device=self.device, gamma=self.gamma, gae_lambda=self.gae_lambda
        )
        start = 0
        for buffer in buffers:
            n = buffer.buffer_size * buffer.n_envs
            part = slice(start, start + n)
            joint.observations[part, 0] = buffer.observations.reshape(n, -1)
            joint.actions[part, 0, : buffer.action_dim] = buffer.actions.reshape(n, -1)
            for name in ("rewards", "returns", "episode_starts", "values", "log_probs", "advantages"):
                getattr(joint, name)[part, 0] = getattr(buffer, name).reshape(n)
            start += n
        joint.pos, joint.full = rows, True
        self.backend.train_joint(self, joint, padded)


ALGORITHMS[True] = MTPPO
