"""What :class:`~sb3_erp.MultiTaskPPO` and :class:`~sb3_erp.MTPPO` share: SB3's PPO over one env
per task, each task's state kept apart, the learn loop of multi-task iterations, their records,
logs and callbacks. How an iteration trains is each subclass's ``_run_iteration``."""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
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
from sb3_erp.common.observations import input_layout
from sb3_erp.common.vec_env import declared_info_keys
from sb3_erp.envs import TASK_SEED_STRIDE
from sb3_erp.mt_ppo.fused.rollout import FusedRollout
from sb3_erp.mt_ppo.fused.update import FusedPPOUpdate, PPOSettings
from sb3_erp.mt_ppo.inference import TaskInference
from sb3_erp.mt_ppo.persistence import MultiTaskPersistence
from sb3_erp.mt_ppo.ppo_update import TaskRollout, UpdateOptions, ppo_update
from sb3_erp.mt_ppo.record import JUMPSTART, IterationRecord
from sb3_erp.mt_ppo.settings import check_batch_size
from sb3_erp.mt_ppo.task_envs import (
    as_vec_env,
    below_model_wrappers,
    check_task_spaces,
    iter_callbacks,
    layout_description,
    task_name,
    wrap_task_env,
)
from sb3_erp.mt_ppo.task_selection import ERPCallback, TaskSelectionCallback
from sb3_erp.mt_ppo.task_state import StateView, TaskSlot

SelfMultiTaskPPOBase = TypeVar("SelfMultiTaskPPOBase", bound="MultiTaskPPOBase")


class MultiTaskPPOBase(TaskInference, MultiTaskPersistence):
    """The base of :class:`~sb3_erp.MultiTaskPPO` and :class:`~sb3_erp.MTPPO`: PPO on several
    tasks, one env each, every task's state (env, normalisation, rollout buffer, last
    observations, episode buffers) kept apart and lent to SB3's attributes for a task's rollout
    or update. ``learn`` runs multi-task iterations, each recorded (an
    :class:`~sb3_erp.common.record.IterationRecord`) and shown to the
    :class:`~sb3_erp.common.callbacks.MultiTaskCallback` s; ``_run_iteration`` is the subclass's.

    ``MultiTaskPPOBase.load(path)`` loads a file of either subclass as the class that saved it.

    :param policy: a policy alias of the subclass, or a policy class.
    :param envs: one environment per task: a VecEnv, or a gymnasium id made into ``n_envs`` copies.
    :param normalize: wrap every task in its own ``VecNormalize``.
    :param normalize_kwargs: keyword arguments of ``VecNormalize`` (``gamma`` defaults to ``gamma``).
    :param fused: take the fused numpy rollouts and updates where the policy allows them.
    :param task_names: names used in the logs; default from the env ids.
    :param episode_info_keys: step-info keys averaged over each iteration's episodes.
    :param n_envs: copies per task when ``envs`` holds ids.
    :param learning_rate: see :class:`~stable_baselines3.PPO`.
    :param n_steps: steps per env per rollout.
    :param batch_size: minibatch size.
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
    :param advantage_normalization: ``"minibatch"`` or ``"task"``.
    :param recompute_advantages: GAE recomputed with the current critic before each epoch after the first.
    :param minibatch_sampling: ``"mixed"`` or ``"stratified"``.
    :param policy_kwargs: keyword arguments of the policy (``action_spaces`` is filled in).
    :param seed: seed of python, numpy, torch, the task choice and env ``j`` of task ``k``
        (``seed + k * TASK_SEED_STRIDE + j``).
    :param ppo_kwargs: any other :class:`~stable_baselines3.PPO` argument.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {}
    #: One network for every task with a one-hot task id in its input (MTPPO).
    shared: ClassVar[bool] = False
    #: Rollouts in the layout a side-by-side evaluation needs (:class:`~sb3_erp.MultiTaskPPO`'s
    #: ``batched_evaluation``); no other algorithm evaluates side by side.
    batched_evaluation: bool = False

    def __init__(
        self,
        policy: str | type[BasePolicy],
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
        if envs is None and _init_setup_model:
            raise TypeError("envs must be a list with one VecEnv (or env id) per task (None only when loading a model)")
        envs = [] if envs is None else envs
        if isinstance(envs, (str, VecEnv)) or (len(envs) == 0 and _init_setup_model):
            raise TypeError("envs must be a non-empty list with one VecEnv (or env id) per task")
        self.normalize = normalize
        self.normalize_kwargs = dict(normalize_kwargs or {})
        self.fused = fused
        #: How the PPO update differs from SB3's (:mod:`sb3_erp.mt_ppo.ppo_update`).
        self.update_options = UpdateOptions(value_clip_loss, advantage_normalization, recompute_advantages, minibatch_sampling)
        self._fused = FusedPPOUpdate()
        self._fused_rollout = FusedRollout(self._fused)
        self._fused_checked = False
        self._fused_reason: str | None = None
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

    @classmethod
    def _class_for(cls, policy_class: type) -> type:
        """The class that builds a saved model of ``policy_class``: ``cls``, or when this base
        loads, the one that saved it (:class:`~sb3_erp.MTPPO` for a shared network)."""
        if cls is not MultiTaskPPOBase:
            return cls
        from sb3_erp.mt_ppo.mt_ppo import MultiTaskPPO
        from sb3_erp.mt_ppo.mtppo import MTPPO

        return MTPPO if getattr(policy_class, "task_id_inputs", False) else MultiTaskPPO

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
        """Whether rollouts and updates take the fused numpy path."""
        if not self.fused:
            return False
        if not self._fused_checked:
            # Once per learn() call (the policy's structure does not change within one).
            self._fused_checked = True
            self._fused_reason = self._fused_unsupported_reason()
            if self._fused_reason is not None:
                self.logger.log(
                    f"{type(self).__name__}: SB3's own rollouts and updates, not the fused ones: {self._fused_reason}"
                )
        return self._fused_reason is None

    def _fused_unsupported_reason(self) -> str | None:
        """Why this model's policy cannot take the fused path (``None``: it can)."""
        raise NotImplementedError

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
        load it with its envs (``load(path, envs=[...])``)."""
        raise NotImplementedError(
            f"{type(self).__name__} has one env per task: load the model with them, "
            f"{type(self).__name__}.load(path, envs=[...])"
        )

    def request_task(self, task: int) -> None:
        """Ask for ``task`` to be trained in the next main-loop iteration (task selection
        callbacks; an algorithm that trains every task every iteration ignores it).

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
                f"({self.task_names}, in this order): {type(self).__name__}.load(path, envs=[...])"
            )
        # The schedule (iteration, history, requested task) is the model's: never reset here.
        self._fused_checked = False
        with self.task_context(0):
            total_timesteps, callback = super()._setup_learn(
                total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
            )
        self._check_budget(total_timesteps - self.num_timesteps)
        if self.observation_layout is not None:
            size = self._input_size()
            self.logger.log(f"{type(self).__name__}: {layout_description(self.observation_layout, size)}")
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

    def _check_budget(self, budget: int) -> None:
        """Warn when ``learn()``'s step budget cannot do what the schedule needs (nothing here).

        :param budget: the steps this ``learn()`` may take.
        """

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
        self._check_selector(found[0] if found else extra[0])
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

    def _check_selector(self, selector: TaskSelectionCallback) -> None:
        """Warn when ``selector`` cannot work as its rule says with this model (nothing here).

        :param selector: the task selection callback of this ``learn()``.
        """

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

    def _run_iteration(self, callback: BaseCallback) -> IterationRecord | None:
        """One multi-task iteration; its record, or ``None`` if a callback stopped it midway."""
        raise NotImplementedError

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
        self: SelfMultiTaskPPOBase,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "MultiTaskPPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMultiTaskPPOBase:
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
        """Warn when an episode budget ended training before some task's first iteration (nothing here)."""
