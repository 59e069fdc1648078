"""What :class:`~sb3_erp.MultiTaskPPO` and :class:`~sb3_erp.MTPPO` share: SB3's PPO over one env per
task, each task's state kept apart, the learn loop, records, logs and callbacks of iterations."""

from __future__ import annotations

import io
import pathlib
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.utils import configure_logger
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_erp.common.multitask.buffers import FastRolloutBuffer, record_truncations
from sb3_erp.common.multitask.callbacks import StopTrainingOnEpisodes
from sb3_erp.common.multitask.normalization import NormalizationStatistics, TaskNormalizers
from sb3_erp.mt_ppo import inference, learn_callbacks, persistence
from sb3_erp.mt_ppo.checks import check_batch_size, short_minibatch_message
from sb3_erp.mt_ppo.fused.engine import FusedBackend
from sb3_erp.mt_ppo.ppo_update import TaskRollout, UpdateOptions, ppo_update
from sb3_erp.mt_ppo.record import IterationRecord, dump_logs, episode_stats, log_record, record_episodes
from sb3_erp.mt_ppo.sb3_backend import Backend, choose_backend
from sb3_erp.mt_ppo.task_envs import layout_description, wrap_task_env
from sb3_erp.mt_ppo.task_policy import TaskPolicy
from sb3_erp.mt_ppo.task_selection import TaskSelectionCallback
from sb3_erp.mt_ppo.task_set import TaskSet
from sb3_erp.mt_ppo.task_state import StepRecorder, TaskSlot, reset_slots, task_buffer

SelfMultiTaskPPOBase = TypeVar("SelfMultiTaskPPOBase", bound="MultiTaskPPOBase")

#: Attributes a save leaves out: envs, per-run state, the history (in the run state) and caches.
_NOT_SAVED = ("tasks", "_iteration_callbacks", "history", "_fused_backend", "_backend")


class MultiTaskPPOBase(PPO):
    """The base of :class:`~sb3_erp.MultiTaskPPO` and :class:`~sb3_erp.MTPPO`: PPO on several tasks,
    one env each, each task's state kept apart (:class:`~sb3_erp.mt_ppo.task_state.TaskSlot`);
    ``learn`` runs the subclass's ``_run_iteration``, records each iteration and shows it to the
    :class:`~sb3_erp.common.multitask.callbacks.MultiTaskCallback` s. ``MultiTaskPPOBase.load(path)`` loads
    a file of either subclass as the class that saved it.

    :param policy: a policy alias of the subclass, or a policy class.
    :param envs: one environment per task: a VecEnv, or a gymnasium id made into ``n_envs`` copies.
    :param normalize: wrap every task in its own ``VecNormalize``.
    :param normalize_kwargs: keyword arguments of ``VecNormalize`` (``gamma`` defaults to ``gamma``).
    :param fused: take the fused numpy rollouts and updates where the policy allows them.
    :param task_names: names used in the logs; default from the env ids.
    :param episode_info_keys: step-info keys averaged over each iteration's episodes.
    :param n_envs: copies per task when ``envs`` holds ids.
    :param n_steps: steps per env per rollout.
    :param batch_size: minibatch size.
    :param gamma: discount factor.
    :param value_clip_loss: ``"sb3"`` or ``"max"`` (see :mod:`sb3_erp.mt_ppo.ppo_update`).
    :param advantage_normalization: ``"minibatch"`` or ``"task"``.
    :param recompute_advantages: GAE recomputed with the current critic before each epoch after the first.
    :param minibatch_sampling: ``"mixed"`` or ``"stratified"``.
    :param policy_kwargs: keyword arguments of the policy (``action_spaces`` is filled in).
    :param seed: seed of python, numpy, torch, the task choice and env ``j`` of task ``k``
        (``seed + k * TASK_SEED_STRIDE + j``).
    :param ppo_kwargs: every other :class:`~stable_baselines3.PPO` argument (the subclasses name them).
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
        n_steps: int = 2048,
        batch_size: int = 64,
        gamma: float = 0.99,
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
        self._fused_backend = FusedBackend()
        self._backend: Backend | None = None
        self.gamma = gamma  # (SB3 sets it too; the envs' normalisation needs it first)
        #: Everything the model knows about its tasks, in one place (see :class:`.TaskSet`).
        self.tasks = TaskSet.build(envs, n_envs, seed, task_names, episode_info_keys, self._wrap, self.shared)
        copies = [env.num_envs for env in self.tasks.envs]
        check_batch_size(batch_size, n_steps, copies, self.shared, self.tasks.names)
        self.task_rng = np.random.default_rng(seed)
        self.history: list[IterationRecord] = []
        self.iteration = 0
        self.num_episodes = 0
        self._requested_task: int | None = None
        self.task_additions: list[dict[str, Any]] = []
        with warnings.catch_warnings():  # SB3's check sees only task 0's envs; short_minibatch_message all rows
            warnings.filterwarnings("ignore", message="You have specified a mini-batch size", category=UserWarning)
            super().__init__(
                policy,
                self.tasks.envs[0] if self.tasks.envs else None,  # type: ignore[arg-type]
                n_steps=n_steps,
                batch_size=batch_size,
                gamma=gamma,
                policy_kwargs=None if policy_kwargs is None else dict(policy_kwargs),
                seed=seed,
                _init_setup_model=_init_setup_model,
                **ppo_kwargs,
            )
        if message := short_minibatch_message(batch_size, n_steps, copies, self.tasks.names, self.shared, minibatch_sampling):
            warnings.warn(message, UserWarning, stacklevel=3)  # the line that built the model

    # --- construction ----------------------------------------------------------------------

    def _setup_model(self) -> None:
        self.policy_kwargs = {**self.policy_kwargs, "action_spaces": self.task_action_spaces}
        if self.rollout_buffer_class is None and isinstance(self.observation_space, spaces.Box):
            self.rollout_buffer_class = FastRolloutBuffer
        super()._setup_model()
        self.tasks.make_slots([self.rollout_buffer, *(task_buffer(self, env) for env in self.tasks.envs[1:])])
        self.policy.set_task(0)

    def _wrap(self, env: VecEnv, name: str, input_size: int | None, task_id: tuple[int, int] | None = None) -> VecEnv:
        """A task's ``env`` as this model steps it (:func:`~sb3_erp.mt_ppo.task_envs.wrap_task_env`)."""
        return wrap_task_env(env, name, input_size, self.normalize, self.normalize_kwargs, self.gamma, task_id)

    def set_random_seed(self, seed: int | None = None) -> None:
        if seed is None:
            return
        super().set_random_seed(seed)
        self.tasks.seed(seed)
        self.task_rng = np.random.default_rng(seed)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), *_NOT_SAVED]

    @property
    def uses_fused_path(self) -> bool:
        """Whether rollouts and updates take the fused numpy path for this policy (if not, the log says why)."""
        return self.backend.name == "fused"

    @property
    def backend(self) -> Backend:
        """What runs the rollouts and updates: the fused engine where the policy allows it
        (``fused``), else SB3's loops (the log says why); chosen once per ``learn()``, or at
        the first call outside one, in :func:`~sb3_erp.mt_ppo.sb3_backend.choose_backend`."""
        if self._backend is None:
            self._backend = choose_backend(self, self._fused_backend, self._fused_unsupported_reason() if self.fused else None)
        return self._backend

    def _fused_unsupported_reason(self) -> str | None:
        """Why this model's policy cannot take the fused path (``None``: it can)."""
        raise NotImplementedError

    def _needs_options_update(self) -> bool:
        """Whether the update is :func:`.ppo_update`: an option away from SB3's, or PopArt (which SB3's would not keep)."""
        return not self.update_options.is_sb3 or getattr(self.policy, "popart", None) is not None

    def _options_update(self, parts: list[TaskRollout]) -> None:
        """:func:`~sb3_erp.mt_ppo.ppo_update.ppo_update` of ``parts`` (the update options are not SB3's)."""
        ppo_update(self, parts, self.update_options, self.n_tasks, joint=self.shared)

    def collect_rollouts(  # type: ignore[override]
        self,
        task: int | str,
        callback: BaseCallback,
        n_rollout_steps: int | None = None,
        episodes: list[dict[str, Any]] | None = None,
        successes: list[float] | None = None,
    ) -> bool:
        """SB3's ``collect_rollouts`` on ``task``: ``n_rollout_steps`` steps per env of its env into
        its rollout buffer with its head, from and back to its own state (last observations,
        episode starts, episode buffers), fused when possible (see ``fused``).

        :param task: task index or name.
        :param callback: callbacks called at every step (``on_step`` sees SB3's ``locals``).
        :param n_rollout_steps: steps per env (default ``n_steps``).
        :param episodes: where each finished episode's info goes too (besides the task's ``ep_info_buffer``).
        :param successes: where each finished episode's ``is_success`` goes too.
        :return: ``False`` if a callback stopped the rollout.
        """
        index = self.task_index(task)
        slot = self.tasks.slots[index]
        steps = self.n_steps if n_rollout_steps is None else n_rollout_steps
        record = self._step_recorder(slot, [] if episodes is None else episodes, [] if successes is None else successes)
        self.policy.set_task(index)
        return self.backend.collect(self, slot, record, callback, steps)

    def _step_recorder(self, slot: TaskSlot, episodes: list[dict[str, Any]], successes: list[float]) -> StepRecorder:
        """What records a step of ``slot``'s task (SB3's ``_update_info_buffer``): its finished
        episodes into its buffers, ``episodes`` and ``successes``, counted in ``num_episodes``, and
        for ``recompute_advantages`` which of its steps were truncations."""
        truncations = self.update_options.recompute_advantages and hasattr(slot.rollout_buffer, "truncations")

        def record(infos: list[dict[str, Any]], dones: np.ndarray) -> None:
            if truncations:
                record_truncations(slot.rollout_buffer, infos, dones)
            self.num_episodes += record_episodes(
                slot.ep_info_buffer, slot.ep_success_buffer, episodes, successes, infos, dones
            )

        return record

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

    @property
    def n_tasks(self) -> int:
        """Number of tasks."""
        return len(self.tasks)

    @property
    def task_names(self) -> list[str]:
        """The tasks' names, in task order (what ``task=`` arguments take besides an index)."""
        return list(self.tasks.names)

    @property
    def task_observation_spaces(self) -> list[spaces.Space]:
        """Every task's own observation space (what ``predict`` takes for that task)."""
        return list(self.tasks.observation_spaces)

    @property
    def task_action_spaces(self) -> list[spaces.Space]:
        """Every task's action space."""
        return list(self.tasks.action_spaces)

    @property
    def task_observation_space(self) -> spaces.Space | None:
        """The shared input every task's observation is put on (the policy's observation space)."""
        return self.tasks.input_space

    @property
    def observation_layout(self) -> dict[str, tuple[int, int]] | None:
        """Where each task's (flattened) observation sits in the shared input, ``None`` when the
        tasks already share one layout (see :mod:`sb3_erp.common.multitask.observations`)."""
        return None if self.tasks.layout is None else dict(self.tasks.layout)

    @property
    def episode_info_keys(self) -> list[str]:
        """The step-info keys recorded per episode (see ``episode_info_keys``)."""
        return list(self.tasks.info_keys)

    @property
    def task_envs(self) -> list[VecEnv]:
        """The tasks' environments, as wrapped by the algorithm (normalisation included); empty
        for a model loaded without envs."""
        return list(self.tasks.envs)

    def task_index(self, task: int | str) -> int:
        """The index of ``task``, given as an index or a name from :attr:`task_names`.

        :param task: task index or name.
        """
        return self.tasks.index(task)

    def task_state(self, task: int | str) -> TaskSlot:
        """``task``'s training state: its env, the rollout buffer its last rollout filled (what its
        update reads), its last observations and episode starts, its last episodes. The rollouts
        and updates read and advance it there; SB3's ``_last_obs``, ``rollout_buffer`` and
        ``ep_info_buffer`` of the algorithm are no task's.

        :param task: task index or name.
        """
        return self.tasks.slots[self.task_index(task)]

    def task_raw_env(self, task: int | str) -> VecEnv | None:
        """The env of ``task`` as given to the model, below the model's wrappers (raw observations
        and rewards), or ``None`` for a model loaded without envs.

        :param task: task index or name.
        """
        return self.tasks.raw_env(task)

    def task_normalization(self, task: int | str) -> VecNormalize | NormalizationStatistics | None:
        """The observation (and reward) normalisation of ``task``: its env's ``VecNormalize``, the
        statistics saved with the model when it has no envs, or ``None`` without normalisation.

        :param task: task index or name.
        """
        return self.tasks.normalization(task)

    def _input_size(self) -> int:
        """Values of the shared observation layout (the policy's input, less the task id if any)."""
        return self.task_observation_space.shape[0] - (self.n_tasks if self.shared else 0)

    def task_policy(self, task: int | str) -> TaskPolicy:
        """A view of ``task`` with SB3's ``predict`` signature, for ``evaluate_policy`` and
        ``EvalCallback`` (raw observations in, see :class:`~sb3_erp.mt_ppo.task_policy.TaskPolicy`).

        :param task: task index or name.
        """
        return TaskPolicy(self, task)

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        task: int | str | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The action of ``task`` for raw observations of that task.

        ``observation`` is what the task's env returns, before any normalisation (one observation
        or a batch); it is normalised with the task's statistics (:meth:`task_normalization`,
        read, never updated) and fed to the task's head. The actions are in the task's own action
        space. On a model of several tasks, ``task`` is required: there is no implied task.

        :param observation: raw observation(s) of ``task``.
        :param state: unused (no recurrent state); returned as given.
        :param episode_start: unused.
        :param deterministic: the mean action instead of a sample.
        :param task: task index or name (see :attr:`task_names`); optional for a one-task model.
        :return: the actions and ``state``.
        """
        return inference.predict_task(self, observation, state, episode_start, deterministic, task)

    def get_vec_normalize_env(self, task: int | str | None = None) -> VecNormalize | TaskNormalizers | None:  # type: ignore[override]
        """The normalisation of ``task`` (its ``VecNormalize``), or without ``task`` on a model of
        several tasks every task's as :class:`~sb3_erp.common.multitask.normalization.TaskNormalizers`, whose
        ``save`` writes them to one file (as SB3's ``CheckpointCallback(save_vecnormalize=True)`` and
        rl-zoo3's ``SaveVecNormalizeCallback`` ask); ``None`` when nothing is normalised.

        :param task: task index or name.
        """
        return inference.every_normalization(self) if task is None else self.task_normalization(task)  # type: ignore[return-value]

    # --- saving and loading ----------------------------------------------------------------

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save the model: every module, the optimizer, each task's normalisation statistics, the
        history and the random states (python, numpy, torch, task choice).

        :param path: where to save (a ``.zip`` is added if missing, as SB3 does).
        :param exclude: attributes not to save.
        :param include: attributes to save that would be excluded.
        """
        # SB3's save writes the instance's __dict__: the run state and the task set's attributes
        # (under the names files have always used) go in for the one call.
        added = {"_run_state": persistence.pickled_run_state(self), **self.tasks.saved_attributes()}
        self.__dict__.update(added)
        try:
            super().save(path, exclude=exclude, include=include)
        finally:
            for key in added:
                del self.__dict__[key]

    def get_parameters(self) -> dict[str, dict]:
        """SB3's ``get_parameters`` and every task's normalisation statistics (``"task_normalization"``),
        so that ``set_parameters`` gives a model that predicts as this one does."""
        return persistence.with_normalization(self, super().get_parameters())

    def set_parameters(
        self, load_path_or_dict: str | dict[str, Any], exact_match: bool = True, device: th.device | str = "auto"
    ) -> None:
        """SB3's ``set_parameters``, every task's normalisation statistics included when the
        parameters hold them (see :meth:`get_parameters`; a file written by :meth:`save` does).

        :param load_path_or_dict: a saved model's path, or a dict as :meth:`get_parameters` returns.
        :param exact_match: SB3's: every state dict must be given, with exactly its keys.
        :param device: where to load the parameters.
        """
        params = persistence.parameters_of(load_path_or_dict, device)
        stats = params.pop(persistence.NORMALIZATION_PARAMETERS, None)
        super().set_parameters(params, exact_match=exact_match, device=device)
        if stats is not None:
            persistence.set_normalization(self, stats)

    def save_checkpoint(self, path: str | pathlib.Path) -> None:
        """Write a run checkpoint: what :meth:`save` writes, as one checksummed pickle, atomically
        (milliseconds, where :meth:`save` takes about 15); :meth:`load_checkpoint` continues from it.

        :param path: the checkpoint file (written as given, no suffix added).
        """
        persistence.save_checkpoint(self, path)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfMultiTaskPPOBase],
        path: str | pathlib.Path | io.BufferedIOBase,
        envs: Sequence[VecEnv | str] | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        restore_rng: bool = True,
        restore_envs: bool = False,
        **kwargs: Any,
    ) -> SelfMultiTaskPPOBase:
        """Load a model saved with :meth:`save` onto ``envs`` (one per task, as at training), or
        without envs to :meth:`predict` (names, spaces and normalisation are in the file). SB3
        model files hold pickles: load only files from a trusted source.

        :param path: the saved model.
        :param envs: the tasks' environments, in the saved order and with the saved spaces; ``None``
            for a model that predicts (every task, raw observations in) but cannot ``learn``.
        :param device: torch device.
        :param custom_objects: objects to use instead of the saved ones (see SB3).
        :param print_system_info: print the saving and loading systems' info.
        :param restore_rng: restore the random states saved with the model, to continue training.
        :param restore_envs: put ``envs`` back where the saved ones stood, to continue a run exactly
            (envs that save their state: ``BatchedVecEnv``); else every env is reset before training.
        :param kwargs: attributes to change on the loaded model; ``env`` (SB3's keyword) is taken as ``envs``.
        """
        if "env" in kwargs:
            if envs is not None:
                raise TypeError("give the tasks' envs once: envs=[...] (env= is SB3's name for the same argument)")
            envs = kwargs.pop("env")
        data, params, state = persistence.read_model(path, device, custom_objects, print_system_info)
        algorithm = persistence.saved_algorithm(data["policy_class"]) if cls is MultiTaskPPOBase else cls
        return persistence.restore(algorithm, path, data, params, state, envs, device, restore_rng, restore_envs, kwargs)

    @classmethod
    def load_checkpoint(
        cls: type[SelfMultiTaskPPOBase],
        path: str | pathlib.Path,
        envs: Sequence[VecEnv | str],
        device: th.device | str = "auto",
        restore_envs: bool = True,
        **kwargs: Any,
    ) -> SelfMultiTaskPPOBase:
        """Load a checkpoint written by :meth:`save_checkpoint`, to continue the run exactly (as
        :meth:`load` with ``restore_rng=True``; checkpoints hold pickles: trusted sources only).

        :param path: the checkpoint file.
        :param envs: the tasks' environments, in the saved order and with the saved spaces.
        :param device: torch device.
        :param restore_envs: put ``envs`` back where the saved ones stood (see :meth:`load`).
        :param kwargs: attributes to change on the loaded model.
        """
        data, params, state = persistence.read_run_checkpoint(path)
        algorithm = persistence.saved_algorithm(data["policy_class"]) if cls is MultiTaskPPOBase else cls
        return persistence.restore(algorithm, path, data, params, state, envs, device, True, restore_envs, kwargs)

    # --- learning --------------------------------------------------------------------------

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        if not self.tasks.envs:
            raise RuntimeError(
                f"this model was loaded without envs, for predict only; to train it, load it with one env per task "
                f"({self.task_names}, in this order): {type(self).__name__}.load(path, envs=[...])"
            )
        # The schedule (iteration, history, requested task) is the model's: never reset here.
        # SB3's _setup_learn, with every task's env and episode buffers where it has its one env's.
        self._backend = None
        self.start_time = time.time_ns()
        if reset_num_timesteps:
            self.num_timesteps = 0
            self._episode_num = 0
        else:
            total_timesteps += self.num_timesteps
        self._total_timesteps = total_timesteps
        self._num_timesteps_at_start = self.num_timesteps
        reset_slots(self.tasks.slots, reset_num_timesteps, self._stats_window_size)
        if not self._custom_logger:
            self._logger = configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        callback = self._init_callback(callback, progress_bar)
        self._check_budget(total_timesteps - self.num_timesteps)
        if self.observation_layout is not None:
            size = self._input_size()
            self.logger.log(f"{type(self).__name__}: {layout_description(self.observation_layout, size)}")
        return total_timesteps, callback

    def _check_budget(self, budget: int) -> None:
        """Warn when ``learn()``'s ``budget`` of steps cannot do what the schedule needs (nothing here)."""

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        steps_left = self._total_timesteps - self.num_timesteps
        callback, progress_bar, selector = learn_callbacks.completed(callback, self.task_names, progress_bar, steps_left)
        self._check_selector(selector)
        callback = super()._init_callback(callback, progress_bar)
        self._iteration_callbacks = learn_callbacks.in_record_order(callback)
        return callback

    def _check_selector(self, selector: TaskSelectionCallback) -> None:
        """Warn when this ``learn()``'s ``selector`` cannot work as its rule says here (nothing here)."""

    def _rollout(self, task: int, callback: BaseCallback, rollouts: int = 1) -> dict[str, float | None] | None:
        """``rollouts`` rollouts of ``n_steps`` on ``task`` into its buffer; the mean of their finished episodes."""
        episodes: list[dict[str, Any]] = []
        successes: list[float] = []
        for _ in range(rollouts):
            if not self.collect_rollouts(task, callback, self.n_steps, episodes, successes):
                return None
        return episode_stats(episodes, successes, self.episode_info_keys)

    def dump_logs(self, iteration: int = 0, task: int | str | None = None) -> None:  # type: ignore[override]
        """SB3's ``dump_logs``, its ``rollout/`` entries from ``task``'s last episodes.

        :param iteration: the iteration logged as ``time/iterations``.
        :param task: task index or name (default: the first task).
        """
        dump_logs(self, self.tasks.slots[0 if task is None else self.task_index(task)], iteration)

    def _run_iteration(self, callback: BaseCallback) -> IterationRecord | None:
        """One multi-task iteration; its record, or ``None`` if a callback stopped it midway."""
        raise NotImplementedError

    def learn(
        self: SelfMultiTaskPPOBase,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMultiTaskPPOBase:
        """Run multi-task iterations until ``total_timesteps`` environment steps (training and
        evaluation, all tasks) have been taken, or a callback stops training.

        :param total_timesteps: budget of environment steps across tasks.
        :param callback: callbacks: a task selector (default :class:`ERPCallback`), ``StopTrainingOnEpisodes``, any of SB3's.
        :param log_interval: dump the logs every ``log_interval`` iterations.
        :param tb_log_name: TensorBoard run name (default: the class's name, ``MultiTaskPPO`` or ``MTPPO``).
        :param reset_num_timesteps: start over (history included) rather than continue.
        :param progress_bar: show a progress bar over timesteps.
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name or type(self).__name__, progress_bar
        )
        callback.on_training_start(locals(), globals())
        spent = learn_callbacks.warn_spent(self._iteration_callbacks, self.num_episodes)
        stopped_by_episodes = False  # (a step budget too short for the jumpstart was said up front)
        while not spent and self.num_timesteps < total_timesteps:
            record = self._run_iteration(callback)
            if record is None:
                break
            self.history.append(record)
            # Every iteration callback sees the record (ERP is added to it) before any may stop.
            keep_going = [c.on_iteration_end(record) for c in self._iteration_callbacks]
            log_record(self.logger, record, self.task_names, self.episode_info_keys)
            if log_interval is not None and self.iteration % log_interval == 0:
                self.dump_logs(self.iteration, record["task"])  # SB3's rollout/ entries: the trained task's episodes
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
