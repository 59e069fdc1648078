"""MultiTaskPPO: SB3's PPO over several tasks, one trained per iteration (the paper's Algorithm 1)."""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_erp.common.policies import BPNNPolicy, IndependentMlpPolicy
from sb3_erp.mt_ppo import growth
from sb3_erp.mt_ppo.base import MultiTaskPPOBase
from sb3_erp.mt_ppo.checks import check_evaluation, resolve_jumpstart
from sb3_erp.mt_ppo.fused.support import unsupported_reason
from sb3_erp.mt_ppo.persistence import ALGORITHMS
from sb3_erp.mt_ppo.ppo_update import TaskRollout
from sb3_erp.mt_ppo.record import ALONE, JUMPSTART, MAIN, IterationRecord, episode_stats, new_record
from sb3_erp.mt_ppo.task_selection import TaskSelectionCallback, jumpstart_shortfall

#: Keyword arguments of MultiTaskPPO that MTPPO does not take, with their defaults (the old
#: spelling ``MultiTaskPPO("SharedMlpPolicy", ...)`` accepted and ignored them at these values).
_NOT_MTPPO = {"eval_updates_normalization": True, "eval_rollouts": 1, "eval_every": 1, "batched_evaluation": False}


class MultiTaskPPO(MultiTaskPPOBase):
    """PPO on several tasks that share one policy of per-task modules (ERP-BPNN and its baselines).

    An *iteration* is one PPO iteration on the selected task (``n_steps`` x ``n_envs`` transitions
    and one ``train()`` on that task's rollout buffer, only its module trainable), followed in the
    main loop by a rollout of the same size on every other task with the latest parameters and no
    update, so that every task's average episodic return is recorded at every iteration.

    Schedule (Algorithm 1): first each task alone for ``jumpstart_iterations`` iterations, in task
    order, laterals frozen, the others not evaluated; then the main loop, where the task trained is
    the one requested by a :class:`~sb3_erp.common.multitask.callbacks.TaskSelectionCallback` passed to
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

    :param policy: ``"BPNNPolicy"``, ``"IndependentMlpPolicy"`` or a :class:`BPNNPolicy` subclass
        (one shared network with a one-hot task id is :class:`~sb3_erp.MTPPO`; ``"SharedMlpPolicy"``
        here builds an ``MTPPO`` and warns that this spelling is deprecated).
    :param envs: one environment per task: a VecEnv, or a gymnasium id made into ``n_envs`` copies.
        Observation spaces may differ (flattened and zero-padded onto one input, see
        :mod:`sb3_erp.common.multitask.observations`), and so may action spaces (each task has its own
        head). Give them without ``VecNormalize``: ``normalize`` adds one per task. ``None`` only
        when loading (see :meth:`load`).
    :param jumpstart_iterations: iterations per task in the jumpstart (the paper's K_init = 20);
        default 20.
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
    :param batch_size: minibatch size, at most one task's rollout (``n_steps`` x its envs).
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
    }
    policy: BPNNPolicy

    def __new__(cls, policy: Any = None, *args: Any, **kwargs: Any) -> Any:
        """The old spelling of MTPPO, ``MultiTaskPPO("SharedMlpPolicy", envs, ...)``, builds an
        :class:`~sb3_erp.MTPPO` and warns; every other policy, a ``MultiTaskPPO``."""
        if cls is MultiTaskPPO and _is_shared(policy):
            from sb3_erp.mt_ppo.mtppo import MTPPO

            warnings.warn(
                "MultiTaskPPO with a shared network (SharedMlpPolicy) is sb3_erp.MTPPO now: "
                'MTPPO("SharedMlpPolicy", envs, ...); MultiTaskPPO("SharedMlpPolicy", ...) will stop working',
                DeprecationWarning,
                stacklevel=2,
            )
            if kwargs.get("jumpstart_iterations") not in (None, 0):
                resolve_jumpstart(kwargs["jumpstart_iterations"], shared=True)  # its error
            kwargs.pop("jumpstart_iterations", None)
            for key, default in _NOT_MTPPO.items():
                if key in kwargs and kwargs.pop(key) != default:
                    raise TypeError(f"MTPPO trains and records every task every iteration: {key} does not apply")
            return MTPPO(policy, *args, **kwargs)
        return super().__new__(cls)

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
        if _is_shared(policy):
            raise TypeError(f"{type(self).__name__} trains per-task modules: a shared network is sb3_erp.MTPPO's")
        self.jumpstart_iterations = resolve_jumpstart(jumpstart_iterations, False)
        check_evaluation(eval_rollouts, eval_every)
        self.eval_updates_normalization = eval_updates_normalization
        self.eval_rollouts = eval_rollouts
        self.eval_every = eval_every
        self.batched_evaluation = batched_evaluation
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
        return unsupported_reason(self)

    def train(self, task: int | str | None = None) -> None:  # type: ignore[override]
        """One PPO update of ``task``'s module (only its parameters trainable) on its rollout
        buffer: fused when possible (see ``fused``), :func:`~sb3_erp.mt_ppo.ppo_update.ppo_update`
        when an update option is not SB3's, else SB3's ``PPO.train``.

        :param task: task index or name; optional for a one-task model.
        """
        index = self.task_index(task) if task is not None or self.n_tasks != 1 else 0
        slot = self.tasks.slots[index]
        self.policy.set_task(index)
        if self._needs_options_update():
            self._options_update([TaskRollout(index, slot.rollout_buffer, slot.last_obs, slot.last_episode_starts)])  # type: ignore[arg-type]
        else:
            self.backend.train(self, slot.rollout_buffer, slot.env.action_space)

    # --- adding tasks ----------------------------------------------------------------------

    #: Each added task: ``{"task": index, "start": iteration its jumpstart starts, "jumpstart":
    #: iterations, "alone": bool}``, in order.
    task_additions: list[dict[str, Any]]

    @property
    def initial_n_tasks(self) -> int:
        """The number of tasks the model was built with."""
        return self.n_tasks - len(self.task_additions)

    def add_task(
        self,
        env: VecEnv | str,
        name: str | None = None,
        jumpstart_iterations: int | None = None,
        alone: bool = False,
        backward_transfer: bool = False,
    ) -> int:
        """Add a task to this model: a new actor and critic module and head for ``env``'s own
        observation and action spaces, its own normalisation, the optimizer grown to match.

        Laterals from every existing module into the new one train with it; nothing flows from
        the new module into the existing ones unless ``backward_transfer`` (then those laterals
        start at exactly zero and train when an existing task trains again). Every existing
        task's ``predict`` and values are unchanged by the addition, bit for bit, and so are its
        module's tensors and Adam moments while the new task trains.

        The next ``learn()`` runs ``jumpstart_iterations`` iterations of the new task alone
        (default: the model's ``jumpstart_iterations``), then the main loop over all tasks with
        the task selection passed to it, or with ``alone`` the new task alone from then on
        (phase ``"alone"``, the progressive-network protocol; the other tasks are not evaluated).

        :param env: the new task's env (a VecEnv, or a gymnasium id made into as many copies as
            the first task has), without ``VecNormalize`` (the model adds one if it normalises).
        :param name: its name (default: from the env's id); must differ from every task's.
        :param jumpstart_iterations: iterations of the new task alone first.
        :param alone: train only the new task after its jumpstart.
        :param backward_transfer: laterals from the new module into the existing ones (set at a
            model's first addition, kept for the next ones).
        :return: the new task's index.
        """
        return growth.add_task(self, env, name, jumpstart_iterations, alone, backward_transfer)

    # --- the schedule ----------------------------------------------------------------------

    def _check_budget(self, budget: int) -> None:
        """Warn when a step budget ends before every task has had its jumpstart.

        :param budget: the steps this ``learn()`` may take.
        """
        size = self.jumpstart_iterations
        left = [
            (i // size, self.n_steps * self.tasks.slots[i // size].env.num_envs)
            for i in range(self.iteration, self._jumpstart_end(initial=True))
        ]
        needed = sum(steps for _, steps in left)
        reached, steps, started = set(), 0, 0
        for task, cost in left:  # as learn()'s loop: an iteration starts while steps < budget
            if steps >= budget:
                break
            reached.add(task)
            steps += cost
            started += 1
        if started == len(left):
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

    def _check_selector(self, selector: TaskSelectionCallback) -> None:
        """Warn when the jumpstart is shorter than the selector's window (its first choices then
        read fewer points than its rule).

        :param selector: the task selection callback of this ``learn()``.
        """
        if self.n_tasks > 1 and not any(r["phase"] == MAIN for r in self.history):
            shortfall = jumpstart_shortfall(
                self.jumpstart_iterations, selector.window, selector.needs_window, type(selector).__name__
            )
            if shortfall is not None:
                warnings.warn(shortfall + ".", stacklevel=6)

    def _jumpstart_end(self, initial: bool = False) -> int:
        """The iteration at which the last jumpstart (the model's or an added task's) ends, or
        with ``initial`` the model's own (each of its first tasks in turn), the one place either is computed."""
        if self.task_additions and not initial:
            last = self.task_additions[-1]
            return int(last["start"] + last["jumpstart"])
        return self.jumpstart_iterations * self.initial_n_tasks

    def _main_iteration(self) -> int:
        """How many main-loop iterations came before this one (``eval_every``'s count)."""
        if not self.task_additions:
            return self.iteration - self._jumpstart_end()
        return sum(record["phase"] == MAIN for record in self.history)

    def _phase_and_task(self) -> tuple[str, int]:
        """Phase and task of the iteration about to run (Algorithm 1, and the tasks added since)."""
        if self.iteration < self._jumpstart_end(initial=True):
            return JUMPSTART, self.iteration // self.jumpstart_iterations
        for addition in reversed(self.task_additions):  # the latest addition that has started
            start, length = addition["start"], addition["jumpstart"]
            if self.iteration < start:
                continue
            if self.iteration < start + length:
                return JUMPSTART, int(addition["task"])
            if addition["alone"]:
                return ALONE, int(addition["task"])
            break
        if self._requested_task is None and not self.history:
            return MAIN, 0  # no jumpstart: nothing to choose from yet
        if self._requested_task is None:
            raise RuntimeError(
                "no task was requested for the main loop: pass a TaskSelectionCallback (e.g. ERPCallback) to learn()"
            )
        return MAIN, self._requested_task

    def _evaluate(self, tasks: list[int], callback: BaseCallback) -> list[dict[str, float | None]] | None:
        """Rollouts of ``tasks`` with the latest parameters and no update: side by side when
        ``batched_evaluation`` can (:meth:`_batches_evaluation`), else one task after the other."""
        normalizers = [unwrap_vec_normalize(self.tasks.slots[task].env) for task in tasks]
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
        slots = [self.tasks.slots[task] for task in tasks]
        results: list[tuple[list[dict[str, Any]], list[float]]] = [([], []) for _ in tasks]
        records = [self._step_recorder(slot, *result) for slot, result in zip(slots, results)]
        finished = self._fused_backend.collect_lockstep(
            self, tasks, slots, records, callback, self.n_steps, self.eval_rollouts
        )
        return [episode_stats(*r, self.episode_info_keys) for r in results] if finished else None

    def _batches_evaluation(self) -> bool:
        """Whether evaluations run side by side: asked for, on the fused path, and a BPNN whose
        tasks share their hidden layers (laterals)."""
        return self.batched_evaluation and self.uses_fused_path and bool(getattr(self.policy.actor, "lateral", False))

    def _run_iteration(self, callback: BaseCallback) -> IterationRecord | None:
        """One iteration of Algorithm 1; its record, or ``None`` if a callback stopped it midway."""
        phase, task = self._phase_and_task()
        # The model's jumpstart freezes the laterals (the paper's); an added task's trains those into it.
        self.policy.freeze_laterals(phase == JUMPSTART and task < self.initial_n_tasks)
        stats: list[dict[str, float | None] | None] = [None] * self.n_tasks
        stats[task] = self._rollout(task, callback)
        if stats[task] is None:
            return None
        self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
        self.train(task)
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

    def _warn_untrained(self) -> None:
        """Warn when an episode budget ended training before some task's first iteration."""
        trained = {record["task"] for record in self.history}
        untrained = [name for k, name in enumerate(self.task_names) if k not in trained]
        if untrained:
            warnings.warn(
                f"training reached its episode budget inside the jumpstart ({self.jumpstart_iterations} iterations per "
                f"task, in task order): {', '.join(untrained)} never trained. Give a larger budget, or a smaller "
                "jumpstart_iterations.",
                stacklevel=3,
            )


def _is_shared(policy: Any) -> bool:
    """Whether ``policy`` (an alias or a class) is one network for every task with a task id input."""
    if isinstance(policy, str):
        return policy == "SharedMlpPolicy"
    return bool(getattr(policy, "task_id_inputs", False))


ALGORITHMS[False] = MultiTaskPPO
