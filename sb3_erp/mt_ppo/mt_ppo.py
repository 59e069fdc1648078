"""MultiTaskPPO: SB3's PPO over several tasks, one trained per iteration (the paper's Algorithm 1)."""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from functools import partial
from typing import Any, ClassVar, TypeVar

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import MaybeCallback, Schedule
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_erp.common.buffers import FastRolloutBuffer, record_truncations
from sb3_erp.common.callbacks import (
    EpisodeProgressBarCallback,
    MultiTaskCallback,
    StopTrainingOnEpisodes,
    TaskEvalCallback,
    TimestepProgressBarCallback,
)
from sb3_erp.common.normalization import NormalizationStatistics
from sb3_erp.common.observations import (
    input_layout,
)
from sb3_erp.common.shared_policy import SharedMlpPolicy
from sb3_erp.common.vec_env import (
    declared_info_keys,
)
from sb3_erp.envs import TASK_SEED_STRIDE
from sb3_erp.mt_ppo.fused import shared_update as fused_shared
from sb3_erp.mt_ppo.fused.rollout import FusedRollout
from sb3_erp.mt_ppo.fused.support import unsupported_reason
from sb3_erp.mt_ppo.fused.update import FusedPPOUpdate, PPOSettings
from sb3_erp.mt_ppo.growth import TaskGrowth
from sb3_erp.mt_ppo.inference import TaskInference
from sb3_erp.mt_ppo.persistence import MultiTaskPersistence
from sb3_erp.mt_ppo.policies import BPNNPolicy, IndependentMlpPolicy
from sb3_erp.mt_ppo.ppo_update import TaskRollout, UpdateOptions, ppo_update
from sb3_erp.mt_ppo.record import JUMPSTART, MAIN, IterationRecord, new_record
from sb3_erp.mt_ppo.settings import check_batch_size, check_evaluation, resolve_jumpstart
from sb3_erp.mt_ppo.shared import JointUpdate
from sb3_erp.mt_ppo.task_envs import (
    as_vec_env,
    below_model_wrappers,
    check_task_spaces,
    iter_callbacks,
    layout_description,
    task_name,
    wrap_task_env,
)
from sb3_erp.mt_ppo.task_selection import ERPCallback, TaskSelectionCallback, jumpstart_shortfall
from sb3_erp.mt_ppo.task_state import StateView, TaskSlot

SelfMultiTaskPPO = TypeVar("SelfMultiTaskPPO", bound="MultiTaskPPO")


class MultiTaskPPO(TaskGrowth, JointUpdate, TaskInference, MultiTaskPersistence):
    """PPO on several tasks that share one policy of per-task modules (ERP-BPNN and its baselines).

    An *iteration* is one PPO iteration on the selected task (``n_steps`` x ``n_envs`` transitions
    and one ``train()`` on that task's rollout buffer, only its module trainable), followed in the
    main loop by a rollout of the same size on every other task with the latest parameters and no
    update, so that every task's average episodic return is recorded at every iteration.

    Schedule (Algorithm 1): first each task alone for ``jumpstart_iterations`` iterations, in task
    order, laterals frozen, the others not evaluated; then the main loop, where the task trained is
    the one requested by a :class:`~sb3_erp.common.callbacks.TaskSelectionCallback` passed to
    ``learn`` (an :class:`~sb3_erp.ERPCallback` with the paper's settings is added if there is none).

    The PPO defaults are SB3's :class:`~stable_baselines3.PPO` defaults (learning rate 3e-4,
    2048 steps, minibatches of 64, 10 epochs, gamma 0.99, GAE 0.95, clip 0.2) and each task's
    module has SB3's ``MlpPolicy`` width, ``[64, 64]``; the paper's reacher settings are
    :data:`sb3_erp.PAPER_HYPERPARAMS` (``MultiTaskPPO(policy, envs, **PAPER_HYPERPARAMS)``).
    Two defaults are the algorithm's rather than SB3's: every task is normalised by its own
    ``VecNormalize`` (ERP compares the progress of tasks whose rewards have different scales),
    and the jumpstart trains each task 20 iterations first (the paper's K_init).

    Every ``learn()`` continues the model's schedule, as SB3's ``learn`` continues its policy:
    the jumpstart happens once per model (also across ``save``/``load``), the history and ERP's
    windows carry on, and the laterals stay trainable. ``reset_num_timesteps`` does only what it
    does in SB3 (restarts the timestep counter and its logging, and resets the envs).

    After training, every call that concerns one task takes it as an argument (an index or a
    name from ``task_names``): ``predict(obs, task=...)`` takes the *raw* observations the task's
    env returns and normalises them with that task's statistics; ``task_policy(task)`` is a view
    of one task for SB3's ``evaluate_policy`` and ``EvalCallback``. ``load(path)`` without envs
    gives a model that predicts for every task.

    :param policy: ``"BPNNPolicy"``, ``"IndependentMlpPolicy"`` or a :class:`BPNNPolicy` subclass.
    :param envs: one environment per task: a VecEnv, or a gymnasium id made into ``n_envs`` copies.
        Observation spaces may differ (flattened and zero-padded onto one input, see
        :mod:`sb3_erp.common.observations`), and so may action spaces (each task has its own
        head). Give them without ``VecNormalize``: ``normalize`` adds one per task. ``None`` only
        when loading (see :meth:`load`).
    :param jumpstart_iterations: iterations per task in the jumpstart (the paper's K_init = 20);
        default 20, and 0 for :class:`~sb3_erp.common.shared_policy.SharedMlpPolicy` (MTPPO has none).
        ``learn`` warns when its budget ends before every task has had its jumpstart.
    :param normalize: wrap every task in its own ``VecNormalize`` (rl-zoo3's ``normalize: true``),
        unless it already has one; the stats of each task travel with ``save``. Default ``True``:
        ERP's slopes compare tasks, and normalised rewards put them on comparable scales.
    :param normalize_kwargs: keyword arguments of ``VecNormalize`` (``gamma`` defaults to ``gamma``).
    :param eval_updates_normalization: whether the evaluation rollouts of non-trained tasks update
        their normalisation statistics. Default ``True``: they are on-policy samples of the same
        task and the paper records their (normalised) returns the same way as the trained task's.
    :param eval_rollouts: rollouts of ``n_steps`` per evaluated (non-trained) task and main-loop
        iteration; its recorded return is the mean over all of their episodes. Default 1 (the
        paper: as many episodes as the trained task's). More gives ERP a less noisy signal at the
        cost of budget (evaluation episodes count, as always).
    :param eval_every: evaluate the other tasks at every ``eval_every``-th main-loop iteration
        only (the first included); the others record nothing (``None``) in between, and ERP is
        fitted to the returns that were recorded, against the iterations they were recorded at.
        Default 1 (the paper: every iteration). With many tasks the evaluation is most of the
        budget (9 of 10 episodes with 10 tasks); ``eval_every=k`` cuts it k-fold
        (``docs/METAWORLD.md`` measures what it changes).
    :param batched_evaluation: evaluate the other tasks of a main-loop iteration side by side,
        one forward of the shared hidden layers per step for all their envs
        (:meth:`~sb3_erp.mt_ppo.fused.rollout.FusedRollout.collect_lockstep`), instead of one task
        after the other. The same evaluation (same envs, policy, Gaussian draws and budget, each
        task's callbacks' ``on_step`` with its own locals), faster with many tasks or wide modules
        (``docs/PERFORMANCE.md``); results agree with the sequential evaluation to float32
        rounding, not bit for bit (modules stack in task order for every task). Needs the fused
        path and a BPNN with laterals (independent modules share nothing to batch); otherwise
        the evaluation is sequential. Default ``False``: the paper's configuration and every
        committed result were made sequentially.
    :param fused: run rollouts and PPO updates with the fused numpy implementations of SB3's
        ``collect_rollouts`` and ``PPO.train`` (:mod:`sb3_erp.mt_ppo.fused.rollout`,
        :mod:`sb3_erp.mt_ppo.fused.update`: same steps, callbacks and random draws, the policy's
        forward and backward hand-written for the stacked modules; results equal to float32
        rounding) when the policy allows it (:func:`~sb3_erp.mt_ppo.fused.support.unsupported_reason`).
        ``False`` always uses SB3's own methods.
    :param task_names: names used in the logs (``task/<name>/...``); default from the env ids.
    :param episode_info_keys: step-info keys averaged over each iteration's episodes into the
        history, the logs and ``metrics.csv`` (e.g. the reachers' ``distance``), read from each
        episode's end as SB3's ``Monitor(info_keywords=...)`` puts them there. Default: the
        ``info_keywords`` the tasks' envs declare (their ``Monitor`` or batched VecEnv), in order.
    :param n_envs: copies per task when ``envs`` holds ids (default 1, as SB3's ``PPO``).
    :param learning_rate: see :class:`~stable_baselines3.PPO`.
    :param n_steps: steps per env per rollout (the paper: 100 = 2 episodes of 50).
    :param batch_size: minibatch size.
    :param n_epochs: epochs per update.
    :param gamma: discount factor.
    :param gae_lambda: GAE lambda.
    :param clip_range: PPO clip range.
    :param ent_coef: entropy coefficient.
    :param vf_coef: value loss coefficient.
    :param max_grad_norm: gradient clipping norm.
    :param normalize_advantage: advantages normalised per minibatch (SB3's default; Meta-World+'s
        MTPPO leaves them as they are).
    :param clip_range_vf: SB3's value clipping: how far an update may move the critic's
        prediction from the rollout's (``None``, SB3's default: no clipping). In units of the
        returns: with unnormalised rewards a clip of 0.2 holds the critic nearly still.
    :param value_clip_loss: with ``clip_range_vf``, SB3's loss on the clipped prediction
        (``"sb3"``) or the larger of the clipped and unclipped squared errors (``"max"``: PPO2,
        Tianshou, CleanRL, TOPPO). See :mod:`sb3_erp.mt_ppo.ppo_update`.
    :param advantage_normalization: with ``normalize_advantage``, standardise each minibatch's
        advantages as a whole (``"minibatch"``, SB3) or each task's samples apart (``"task"``,
        TOPPO; the same for a policy that trains one task an update).
    :param recompute_advantages: recompute GAE with the current critic before every epoch after
        the first (Tianshou's ``recompute_advantage``); the value clipping's reference moves with it.
    :param minibatch_sampling: ``"mixed"`` (SB3's random permutation) or ``"stratified"``
        (every minibatch holds each task's share of the rollout, TOPPO; for MTPPO's joint update).
        Any of these four away from SB3's setting runs :func:`~sb3_erp.mt_ppo.ppo_update.ppo_update`
        (torch) for the update instead of SB3's or the fused one; rollouts stay fused where they were.
    :param policy_kwargs: keyword arguments of the policy (``action_spaces`` is filled in).
    :param seed: seed of python, numpy, torch, the task choice and env ``j`` of task ``k``
        (``seed + k * TASK_SEED_STRIDE + j``).
    :param ppo_kwargs: any other :class:`~stable_baselines3.PPO` argument.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "BPNNPolicy": BPNNPolicy,
        "IndependentMlpPolicy": IndependentMlpPolicy,
        "SharedMlpPolicy": SharedMlpPolicy,
    }
    policy: BPNNPolicy

    def __init__(
        self,
        policy: str | type[BPNNPolicy],
        envs: Sequence[VecEnv | str],
        jumpstart_iterations: int | None = None,
        normalize: bool = True,
        normalize_kwargs: dict[str, Any] | None = None,
        eval_updates_normalization: bool = True,
        eval_rollouts: int = 1,
        eval_every: int = 1,
        batched_evaluation: bool = False,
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
        if envs is None and _init_setup_model:
            raise TypeError("envs must be a list with one VecEnv (or env id) per task (None only when loading a model)")
        envs = [] if envs is None else envs
        if isinstance(envs, (str, VecEnv)) or (len(envs) == 0 and _init_setup_model):
            raise TypeError("envs must be a non-empty list with one VecEnv (or env id) per task")
        policy_class = self.policy_aliases.get(policy, policy) if isinstance(policy, str) else policy
        #: MTPPO: one network for every task, a one-hot task id in its input, one update on all tasks.
        self.shared = bool(getattr(policy_class, "task_id_inputs", False))
        self.jumpstart_iterations = resolve_jumpstart(jumpstart_iterations, self.shared)
        check_evaluation(eval_rollouts, eval_every)
        self.normalize = normalize
        self.normalize_kwargs = dict(normalize_kwargs or {})
        self.eval_updates_normalization = eval_updates_normalization
        self.eval_rollouts = eval_rollouts
        self.eval_every = eval_every
        self.batched_evaluation = batched_evaluation
        self.fused = fused
        #: How the PPO update differs from SB3's (:mod:`sb3_erp.mt_ppo.ppo_update`).
        self.update_options = UpdateOptions(value_clip_loss, advantage_normalization, recompute_advantages, minibatch_sampling)
        self._fused = FusedPPOUpdate()
        self._fused_rollout = FusedRollout(self._fused)
        self._fused_checked = False
        self._fused_reason: str | None = None
        self._fused_shared = fused_shared.FusedSharedUpdate()
        user_envs = [
            as_vec_env(env, n_envs, None if seed is None else seed + k * TASK_SEED_STRIDE) for k, env in enumerate(envs)
        ]
        #: The tasks' envs as given, below the model's wrappers (raw observations and rewards).
        self._raw_envs = [below_model_wrappers(env) for env in user_envs]
        #: Each task's normalisation statistics when the model has no envs (loaded for inference).
        self._detached_normalization: list[NormalizationStatistics | None] = []
        self.task_names = list(task_names) if task_names is not None else [task_name(e, k) for k, e in enumerate(user_envs)]
        if len(self.task_names) != len(user_envs) or len(set(self.task_names)) != len(self.task_names):
            raise ValueError(f"task_names must be {len(user_envs)} distinct names, got {self.task_names}")
        #: Every task's own observation space (what ``predict`` takes for that task).
        self.task_observation_spaces = [e.observation_space for e in user_envs]
        check_task_spaces(user_envs, self.task_names)
        #: The step-info keys recorded per episode (see ``episode_info_keys``).
        self.episode_info_keys = (
            list(episode_info_keys) if episode_info_keys is not None else declared_info_keys(self._raw_envs)
        )
        #: Where each task's (flattened) observation sits in the shared input, ``None`` when the
        #: tasks already share one layout (see :mod:`sb3_erp.common.observations`).
        self.observation_layout = input_layout(self.task_names, self.task_observation_spaces)
        size = None if self.observation_layout is None else max(stop for _, stop in self.observation_layout.values())
        self._task_envs = [
            wrap_task_env(
                env,
                self.task_names[k],
                size,
                normalize,
                self.normalize_kwargs,
                gamma,
                (k, len(user_envs)) if self.shared else None,
            )
            for k, env in enumerate(user_envs)
        ]
        self.task_observation_space = self._task_envs[0].observation_space if self._task_envs else None
        self.task_action_spaces = [e.action_space for e in self._task_envs]

        for k, env in enumerate(self._task_envs):
            check_batch_size(batch_size, n_steps, env.num_envs, k)
        self.task_rng = np.random.default_rng(seed)
        self.history: list[IterationRecord] = []
        self.iteration = 0
        self.num_episodes = 0
        self._bound_task: int | None = None
        self._requested_task: int | None = None
        self._iteration_episodes: list[dict[str, Any]] = []
        self._iteration_successes: list[float] = []
        self._slots: list[TaskSlot] = []
        self.task_additions: list[dict[str, Any]] = []
        super().__init__(
            policy,
            self._task_envs[0] if self._task_envs else None,  # type: ignore[arg-type]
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
            policy_kwargs=None if policy_kwargs is None else dict(policy_kwargs),
            seed=seed,
            _init_setup_model=_init_setup_model,
            **ppo_kwargs,
        )

    # --- construction ----------------------------------------------------------------------

    def _setup_model(self) -> None:
        self.policy_kwargs = {**self.policy_kwargs, "action_spaces": self.task_action_spaces}
        if self.rollout_buffer_class is None and isinstance(self.observation_space, spaces.Box):
            self.rollout_buffer_class = FastRolloutBuffer
        super()._setup_model()
        self._slots = []
        for k, env in enumerate(self._task_envs):
            buffer = (
                self.rollout_buffer
                if k == 0
                else self.rollout_buffer_class(
                    self.n_steps,
                    self.observation_space,  # type: ignore[arg-type]
                    env.action_space,
                    device=self.device,
                    gamma=self.gamma,
                    gae_lambda=self.gae_lambda,
                    n_envs=env.num_envs,
                    **self.rollout_buffer_kwargs,
                )
            )
            self._slots.append(TaskSlot(env=env, rollout_buffer=buffer))
        self.policy.set_task(0)

    def set_random_seed(self, seed: int | None = None) -> None:
        if seed is None:
            return
        super().set_random_seed(seed)
        for k, env in enumerate(self._task_envs):
            env.seed(seed + k * TASK_SEED_STRIDE)
            env.action_space.seed(seed + k * TASK_SEED_STRIDE)
        self.task_rng = np.random.default_rng(seed)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "_task_envs",
            "_raw_envs",
            "_detached_normalization",
            "_slots",
            "_bound_task",
            "_iteration_episodes",
            "_iteration_successes",
            "_iteration_callbacks",
            "history",
            "_fused",
            "_fused_rollout",
            "_fused_checked",
            "_fused_reason",
            "_fused_shared",
        ]

    @property
    def uses_fused_path(self) -> bool:
        """Whether rollouts and updates take the fused numpy path (see ``fused``), as decided for
        the current policy (the reason it does not is in the log)."""
        return self._use_fused()

    def _use_fused(self) -> bool:
        """Whether rollouts and updates take the fused numpy path (for ``SharedMlpPolicy``:
        :mod:`~sb3_erp.mt_ppo.fused.shared_update`'s update and the same fused rollouts)."""
        if not self.fused:
            return False
        if not self._fused_checked:
            # Once per learn() call (the policy's structure does not change within one).
            self._fused_checked = True
            self._fused_reason = fused_shared.unsupported_reason(self) if self.shared else unsupported_reason(self)
            if self._fused_reason is not None:
                self.logger.log(f"MultiTaskPPO: SB3's own rollouts and updates, not the fused ones: {self._fused_reason}")
        return self._fused_reason is None

    def train(self) -> None:
        """One PPO update on the active task's rollout buffer (fused when possible, see ``fused``)."""
        if self._needs_options_update():
            self._options_update(
                [TaskRollout(self._bound_task or 0, self.rollout_buffer, self._last_obs, self._last_episode_starts)]
            )  # type: ignore[arg-type]
        elif self._use_fused() and not self.shared:
            self._fused_train(self._fused.train, self.rollout_buffer, canonical=self.batched_evaluation)
        else:
            super().train()

    def _needs_options_update(self) -> bool:
        """Whether the update is :func:`~sb3_erp.mt_ppo.ppo_update.ppo_update`: an update option
        away from SB3's, or a policy with PopArt (whose statistics SB3's update would not keep)."""
        return not self.update_options.is_sb3 or getattr(self.policy, "popart", None) is not None

    def _options_update(self, parts: list[TaskRollout]) -> None:
        """:func:`~sb3_erp.mt_ppo.ppo_update.ppo_update` of ``parts`` (the update options are not SB3's)."""
        if self.update_options.recompute_advantages and not all(hasattr(p.buffer, "truncations") for p in parts):
            raise ValueError(
                "recompute_advantages needs sb3_erp's FastRolloutBuffer (Box inputs, no rollout_buffer_class of your own)"
            )
        ppo_update(self, parts, self.update_options, self.n_tasks, joint=self.shared)

    def _fused_train(self, update: Callable[..., int], buffer: RolloutBuffer, **kwargs: Any) -> None:
        """``PPO.train``'s bookkeeping around a fused ``update`` of ``buffer``: the learning rate
        and clip range of this point of the schedule in, the update count and its log entry out."""
        self._update_learning_rate(self.policy.optimizer)
        settings = PPOSettings.of(self, self.clip_range(self._current_progress_remaining))  # type: ignore[operator]
        self._n_updates += update(self.policy, buffer, settings, self.logger, **kwargs)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """SB3's ``collect_rollouts`` (fused when possible, see ``fused``).

        :param env: the active task's env.
        :param callback: callbacks called at every step.
        :param rollout_buffer: buffer to fill.
        :param n_rollout_steps: steps per env.
        """
        if not self._use_fused():
            return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        stream = StateView.of_algorithm(self, env, rollout_buffer)
        return self._fused_rollout.collect(self, stream, callback, n_rollout_steps, self.batched_evaluation)

    # --- tasks -----------------------------------------------------------------------------

    def set_env(self, env: Any, force_reset: bool = True) -> None:
        """Not for a multi-task model, which has one env per task: to train a loaded model,
        load it with its envs (``MultiTaskPPO.load(path, envs=[...])``)."""
        raise NotImplementedError(
            "MultiTaskPPO has one env per task: load the model with them, MultiTaskPPO.load(path, envs=[...])"
        )

    def request_task(self, task: int) -> None:
        """Ask for ``task`` to be trained in the next main-loop iteration (task selection callbacks).

        :param task: task index.
        """
        if not 0 <= task < self.n_tasks:
            raise ValueError(f"requested task {task} out of range for {self.n_tasks} tasks")
        self._requested_task = int(task)

    @contextmanager
    def task_context(self, task: int | str) -> Iterator[None]:
        """Lend ``task``'s state to SB3's attributes for the calls inside: its env (``env``,
        ``n_envs``, ``action_space``), its rollout buffer, its last observations and episode
        buffers, and the policy's head and trainable parameters; what those calls advance goes
        back to the task's slot at the end. This is how the training loop calls SB3's own
        ``collect_rollouts`` and ``train``; to call them yourself::

            with model.task_context("Reacher3DoF-v0"):
                model.train()

        :param task: task index or name.
        """
        index = self.task_index(task)
        if self._bound_task is not None:
            raise RuntimeError(f"task {self._bound_task}'s context is open: task contexts do not nest")
        slot = self._slots[index]
        self._bound_task = index
        self.env, self._vec_normalize_env = slot.env, unwrap_vec_normalize(slot.env)
        self.rollout_buffer = slot.rollout_buffer
        self._last_obs, self._last_episode_starts = slot.last_obs, slot.last_episode_starts  # type: ignore[assignment]
        self.ep_info_buffer, self.ep_success_buffer = slot.ep_info_buffer, slot.ep_success_buffer
        self.action_space, self.n_envs = slot.env.action_space, slot.env.num_envs
        self.policy.set_task(index)
        try:
            yield
        finally:
            slot.last_obs, slot.last_episode_starts = self._last_obs, self._last_episode_starts  # type: ignore[assignment]
            slot.ep_info_buffer, slot.ep_success_buffer = self.ep_info_buffer, self.ep_success_buffer  # type: ignore[assignment]
            self._bound_task = None

    # --- learning --------------------------------------------------------------------------

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        if not self._task_envs:
            raise RuntimeError(
                f"this model was loaded without envs, for predict only; to train it, load it with one env per task "
                f"({self.task_names}, in this order): MultiTaskPPO.load(path, envs=[...])"
            )
        # The schedule (iteration, history, requested task) is the model's: never reset here.
        self._fused_checked = False
        with self.task_context(0):
            total_timesteps, callback = super()._setup_learn(
                total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
            )
        self._warn_short_jumpstart(total_timesteps - self.num_timesteps)
        if self.observation_layout is not None:
            size = self._input_size()
            self.logger.log(f"MultiTaskPPO: {layout_description(self.observation_layout, size)}")
        for k, slot in enumerate(self._slots):
            if k == 0:
                continue  # SB3's _setup_learn above, in task 0's context
            # As SB3 does for its env: reset when starting over or when never reset.
            if reset_num_timesteps or slot.last_obs is None:
                slot.last_obs = slot.env.reset()  # type: ignore[assignment]
                slot.last_episode_starts = np.ones((slot.env.num_envs,), dtype=bool)
            if reset_num_timesteps or not slot.ep_info_buffer.maxlen:
                slot.ep_info_buffer = deque(maxlen=self._stats_window_size)
                slot.ep_success_buffer = deque(maxlen=self._stats_window_size)
        return total_timesteps, callback

    def _warn_short_jumpstart(self, budget: int) -> None:
        """Warn when a step budget ends before every task has had its jumpstart.

        :param budget: the steps this ``learn()`` may take.
        """
        size = self.jumpstart_iterations
        left = [
            (i // size, self.n_steps * self._slots[i // size].env.num_envs)
            for i in range(self.iteration, size * self.initial_n_tasks)
        ]
        needed = sum(steps for _, steps in left)
        reached, steps, started = set(), 0, 0
        for task, cost in left:  # as learn()'s loop: an iteration starts while steps < budget
            if steps >= budget:
                break
            reached.add(task)
            steps += cost
            started += 1
        if self.shared or started == len(left):
            return
        trained = {record["task"] for record in self.history}
        untrained = [name for k, name in enumerate(self.task_names) if k not in reached | trained]
        warnings.warn(
            f"learn() has a budget of {budget:,} steps, and the rest of the jumpstart ({size} iterations per task, "
            f"in task order) needs {needed:,}: training stops inside it"
            + (f", and {', '.join(untrained)} will not train at all" if untrained else "")
            + ". Give learn() at least that many steps, or a smaller jumpstart_iterations.",
            stacklevel=4,
        )

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        every = list(iter_callbacks(callback))
        found = [c for c in every if isinstance(c, TaskSelectionCallback)]
        if len(found) > 1:
            raise ValueError(f"at most one task selection callback per learn() call, got {[type(c).__name__ for c in found]}")
        untargeted = [c for c in every if isinstance(c, EvalCallback) and not isinstance(c, TaskEvalCallback)]
        if untargeted and self.n_tasks > 1:
            raise ValueError(
                f"{type(untargeted[0]).__name__} evaluates one policy, and this model has {self.n_tasks} tasks "
                f"({self.task_names}): use sb3_erp.TaskEvalCallback(eval_env, task=..., ...), one per task to evaluate"
            )
        extra: list[BaseCallback] = [] if found else [ERPCallback()]
        selector = found[0] if found else extra[0]
        if not self.shared and self.n_tasks > 1 and not any(r["phase"] == MAIN for r in self.history):
            shortfall = jumpstart_shortfall(
                self.jumpstart_iterations, selector.window, selector.needs_window, type(selector).__name__
            )
            if shortfall is not None:
                warnings.warn(shortfall + ".", stacklevel=4)
        budgets = [c.max_episodes for c in every if isinstance(c, StopTrainingOnEpisodes)]
        if progress_bar:
            # With an episode budget the bar counts episodes; either bar stops at its budget, which
            # the last iteration may pass (SB3's would show e.g. 20,480/20,000).
            steps = self._total_timesteps - self.num_timesteps
            extra.append(EpisodeProgressBarCallback(min(budgets)) if budgets else TimestepProgressBarCallback(steps))
            progress_bar = False
        if extra:
            callback = [*(callback if isinstance(callback, list) else [callback] if callback is not None else []), *extra]
        callback = super()._init_callback(callback, progress_bar)
        iteration_callbacks = [c for c in iter_callbacks(callback) if isinstance(c, MultiTaskCallback)]
        # The task selector runs first, so the record every other callback sees carries ERP.
        self._iteration_callbacks = sorted(iteration_callbacks, key=lambda c: not isinstance(c, TaskSelectionCallback))
        return callback

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        """SB3's episode and success buffers, and this iteration's finished episodes (the active task's)."""
        assert self.ep_info_buffer is not None and self.ep_success_buffer is not None
        if self.update_options.recompute_advantages and dones is not None and hasattr(self.rollout_buffer, "truncations"):
            record_truncations(self.rollout_buffer, infos, dones)
        self._record_episodes(
            self.ep_info_buffer, self.ep_success_buffer, self._iteration_episodes, self._iteration_successes, infos, dones
        )

    def _record_episodes(
        self,
        ep_info_buffer: deque,
        ep_success_buffer: deque,
        episodes: list[dict[str, Any]],
        successes: list[float],
        infos: list[dict[str, Any]],
        dones: np.ndarray | None = None,
    ) -> None:
        """A step's finished episodes into one task's SB3 buffers and its iteration's lists.

        Given ``dones``, only the finished envs' infos are read: SB3 records a success only at
        an episode's end (never without ``dones``), and Monitor (and ``BatchedVecEnv``) report
        ``episode`` only there, so the result is SB3's without two dict lookups per env and step.
        """
        for i in range(len(infos)) if dones is None else np.asarray(dones).nonzero()[0]:
            info = infos[i]
            episode = info.get("episode")
            if episode is not None:
                ep_info_buffer.append(episode)
                episodes.append(episode)
                self.num_episodes += 1
            success = info.get("is_success")
            if success is not None and dones is not None:
                ep_success_buffer.append(success)
                successes.append(float(success))

    def _phase_and_task(self) -> tuple[str, int]:
        """Phase and task of the iteration about to run (Algorithm 1)."""
        if self.iteration < self.jumpstart_iterations * self.initial_n_tasks:
            return JUMPSTART, self.iteration // self.jumpstart_iterations
        grown = self._grown_phase_and_task()
        if grown is not None:
            return grown
        if self._requested_task is None and not self.history:
            return MAIN, 0  # no jumpstart: nothing to choose from yet
        if self._requested_task is None:
            raise RuntimeError(
                "no task was requested for the main loop: pass a TaskSelectionCallback (e.g. ERPCallback) to learn()"
            )
        return MAIN, self._requested_task

    def _rollout(self, task: int, callback: BaseCallback, rollouts: int = 1) -> dict[str, float | None] | None:
        """``rollouts`` rollouts of ``n_steps`` on ``task`` into its buffer; the mean of their finished episodes."""
        self._iteration_episodes, self._iteration_successes = [], []
        with self.task_context(task):
            for _ in range(rollouts):
                if not self.collect_rollouts(self.env, callback, self.rollout_buffer, n_rollout_steps=self.n_steps):
                    return None
        return self._episode_stats(self._iteration_episodes, self._iteration_successes)

    def _episode_stats(self, episodes: list[dict[str, Any]], successes: list[float]) -> dict[str, float | None]:
        """A rollout's record entries: the means over its finished episodes (``None``: none, or not reported)."""
        keys = {"return": "r", "return_norm": "r_norm", **{k: k for k in self.episode_info_keys}}
        stats: dict[str, float | None] = {
            name: float(np.mean([e[key] for e in episodes])) if episodes and all(key in e for e in episodes) else None
            for name, key in keys.items()
        }
        # SB3's is_success, reported at an episode's end (Meta-World, goal envs, ...).
        stats["success_rate"] = float(np.mean(successes)) if successes else None
        return stats

    def _evaluate(self, tasks: list[int], callback: BaseCallback) -> list[dict[str, float | None]] | None:
        """Rollouts of ``tasks`` with the latest parameters and no update: side by side when
        ``batched_evaluation`` can (:meth:`_batches_evaluation`), else one task after the other."""
        normalizers = [unwrap_vec_normalize(self._slots[task].env) for task in tasks]
        training = [n.training if n is not None else False for n in normalizers]
        for normalizer in normalizers:
            if normalizer is not None and not self.eval_updates_normalization:
                normalizer.training = False
        try:
            if len(tasks) > 1 and self._batches_evaluation():
                return self._evaluate_side_by_side(tasks, callback)
            stats = []
            for task in tasks:
                record = self._rollout(task, callback, self.eval_rollouts)
                if record is None:
                    return None
                stats.append(record)
            return stats
        finally:
            for normalizer, was_training in zip(normalizers, training):
                if normalizer is not None:
                    normalizer.training = was_training

    def _evaluate_side_by_side(self, tasks: list[int], callback: BaseCallback) -> list[dict[str, float | None]] | None:
        """:meth:`_evaluate` by :meth:`FusedRollout.collect_lockstep`, each task's state from and back to its slot."""
        slots = [self._slots[task] for task in tasks]
        results: list[tuple[list[dict[str, Any]], list[float]]] = [([], []) for _ in tasks]
        streams = [
            StateView.of_slot(slot, partial(self._record_episodes, slot.ep_info_buffer, slot.ep_success_buffer, *result))
            for slot, result in zip(slots, results)
        ]
        finished = self._fused_rollout.collect_lockstep(self, tasks, streams, callback, self.n_steps, self.eval_rollouts)
        return [self._episode_stats(*r) for r in results] if finished else None

    def _batches_evaluation(self) -> bool:
        """Whether evaluations run side by side: asked for, on the fused path, and a BPNN whose
        tasks share their hidden layers (laterals)."""
        actor = getattr(self.policy, "actor", None)  # a SharedMlpPolicy has none
        return self.batched_evaluation and self._use_fused() and bool(getattr(actor, "lateral", False))

    def _run_iteration(self, callback: BaseCallback) -> IterationRecord | None:
        """One multi-task iteration; its record, or ``None`` if a callback stopped it midway."""
        if self.shared:
            return self._run_shared_iteration(callback)
        phase, task = self._phase_and_task()
        # The model's jumpstart freezes the laterals (the paper's); an added task's trains those into it.
        self.policy.freeze_laterals(phase == JUMPSTART and task < self.initial_n_tasks)
        stats: list[dict[str, float | None] | None] = [None] * self.n_tasks
        stats[task] = self._rollout(task, callback)
        if stats[task] is None:
            return None
        self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
        with self.task_context(task):
            self.train()
        if phase == MAIN and self._main_iteration() % self.eval_every == 0:
            others = [other for other in range(self.n_tasks) if other != task]
            evaluated = self._evaluate(others, callback)
            if evaluated is None:
                return None
            for other, record in zip(others, evaluated):
                stats[other] = record
        # Consumed only now: an iteration a callback stopped midway runs again on the next learn().
        self._requested_task = None
        self.iteration += 1
        return new_record(self, phase, task, stats)

    def _log_record(self, record: IterationRecord) -> None:
        self.logger.record("multitask/iteration", record["iteration"])
        self.logger.record("multitask/episodes", record["episodes"])
        self.logger.record("multitask/trained_task", -1 if record["task"] is None else record["task"])  # -1: all
        self.logger.record("multitask/jumpstart", int(record["phase"] == JUMPSTART))
        for k, name in enumerate(self.task_names):
            for key in ("return", "return_norm", *self.episode_info_keys, "success_rate", "erp"):
                if record.get(key) is not None and record[key][k] is not None:
                    self.logger.record(f"task/{name}/{key}", record[key][k])

    def learn(
        self: SelfMultiTaskPPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "MultiTaskPPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMultiTaskPPO:
        """Run multi-task iterations until ``total_timesteps`` environment steps (training and
        evaluation, all tasks) have been taken, or a callback stops training.

        :param total_timesteps: budget of environment steps across tasks.
        :param callback: callbacks; a :class:`TaskSelectionCallback` among them chooses the task
            (default :class:`ERPCallback`); :class:`~sb3_erp.StopTrainingOnEpisodes` sets an episode budget.
        :param log_interval: dump the logs every ``log_interval`` iterations.
        :param tb_log_name: TensorBoard run name.
        :param reset_num_timesteps: start over (history included) rather than continue.
        :param progress_bar: show a progress bar over timesteps.
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        budgets = [c for c in self._iteration_callbacks if isinstance(c, StopTrainingOnEpisodes)]
        spent = [c.max_episodes for c in budgets if self.num_episodes >= c.max_episodes]
        if spent:
            warnings.warn(
                f"StopTrainingOnEpisodes({min(spent):,}) counts the model's episodes, and this model has run "
                f"{self.num_episodes:,} already: nothing to train. To train N more, pass "
                f"StopTrainingOnEpisodes(model.num_episodes + N).",
                stacklevel=2,
            )
        stopped_by_episodes = False  # (a step budget too short for the jumpstart was said up front)
        while not spent and self.num_timesteps < total_timesteps:
            record = self._run_iteration(callback)
            if record is None:
                break
            self.history.append(record)
            # Every iteration callback sees the record (ERP is added to it) before any may stop.
            keep_going = [c.on_iteration_end(record) for c in self._iteration_callbacks]
            self._log_record(record)
            if log_interval is not None and self.iteration % log_interval == 0:
                with self.task_context(0 if record["task"] is None else record["task"]):
                    self.dump_logs(self.iteration)  # SB3's rollout/ entries: the trained task's episodes
            stopped_by_episodes = any(
                not go and isinstance(c, StopTrainingOnEpisodes) for c, go in zip(self._iteration_callbacks, keep_going)
            )
            if not all(keep_going):
                break
        if stopped_by_episodes:
            self._warn_untrained()
        callback.on_training_end()
        return self

    def _warn_untrained(self) -> None:
        """Warn when an episode budget ended training before some task's first iteration."""
        trained = {record["task"] for record in self.history}
        untrained = [name for k, name in enumerate(self.task_names) if k not in trained]
        if untrained and not self.shared:
            warnings.warn(
                f"training reached its episode budget inside the jumpstart ({self.jumpstart_iterations} iterations per "
                f"task, in task order): {', '.join(untrained)} never trained. Give a larger budget, or a smaller "
                "jumpstart_iterations.",
                stacklevel=3,
            )
