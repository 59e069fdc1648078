"""Callbacks for :class:`sb3_erp.MultiTaskPPO` that hold nothing of the algorithm: the per-iteration
event, budgets, progress bars and per-task evaluation (task selection: ``sb3_erp.mt_ppo.task_selection``).

They are ordinary SB3 callbacks and compose with any others through ``CallbackList``. On top of
SB3's events, :class:`MultiTaskCallback` has one more, ``on_iteration_end(record)``, which
``MultiTaskPPO`` calls after every multi-task iteration (training rollout, update and the other
tasks' evaluation) with that iteration's record (see ``MultiTaskPPO.history``).
"""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Callable
from typing import Any, Protocol

from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback, EventCallback, ProgressBarCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_erp.common.multitask.record import IterationRecord


class MultiTaskModel(Protocol):
    """What these callbacks read of a multi-task algorithm (``sb3_erp.MultiTaskPPO``), named here
    so that ``common`` needs no import of the algorithm."""

    n_tasks: int
    task_names: list[str]
    history: list[dict[str, Any]]
    num_episodes: int
    num_timesteps: int
    task_rng: Any

    def request_task(self, task: int) -> None: ...

    def task_policy(self, task: int | str) -> Any: ...

    def task_raw_env(self, task: int | str) -> VecEnv | None: ...


def locals_updater(callback: BaseCallback) -> Callable[[dict[str, Any]], None]:
    """``callback.update_locals``, or one ``dict.update`` when that is all it would amount to.

    SB3 hands every callback of a tree the same ``locals`` dict at ``on_training_start``, and
    ``update_locals`` then updates that one dict once per callback, a dozen microseconds a step
    for six callbacks. When every callback in the tree still holds the root's dict and none
    overrides ``update_locals`` or how it reaches its children, one update of the shared dict
    leaves every callback's ``locals`` exactly as the full walk would; otherwise the full walk runs.

    :param callback: the root of the callback tree (as passed to ``collect_rollouts``).
    """
    shared = callback.locals
    stack = [callback]
    while stack:
        node = stack.pop()
        if type(node).update_locals is not BaseCallback.update_locals or node.locals is not shared:
            return callback.update_locals
        walk = type(node).update_child_locals
        if walk is CallbackList.update_child_locals:
            stack.extend(node.callbacks)  # type: ignore[attr-defined]
        elif walk in (EventCallback.update_child_locals, EvalCallback.update_child_locals):
            if node.callback is not None:  # type: ignore[attr-defined]
                stack.append(node.callback)  # type: ignore[attr-defined]
        elif walk is not BaseCallback.update_child_locals:
            return callback.update_locals
    return shared.update


class MultiTaskCallback(BaseCallback):
    """Base class of callbacks that act once per multi-task iteration.

    :param verbose: verbosity.
    """

    model: MultiTaskModel  # type: ignore[assignment]

    def on_iteration_end(self, record: IterationRecord) -> bool:
        """Called by ``MultiTaskPPO`` after every iteration; returning ``False`` stops training.

        :param record: the iteration's record, which the callback may extend (e.g. with ERP values).
        """
        return self._on_iteration_end(record)

    def _on_iteration_end(self, record: IterationRecord) -> bool:
        return True

    def _on_step(self) -> bool:
        return True


class StopTrainingOnEpisodes(MultiTaskCallback):
    """Stop at the end of the first iteration by which ``max_episodes`` episodes (all tasks,
    training and evaluation) have finished: the paper's budget is 100K episodes.

    :param max_episodes: episode budget.
    :param verbose: verbosity.
    """

    def __init__(self, max_episodes: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        if max_episodes < 1:
            raise ValueError(f"max_episodes must be >= 1, got {max_episodes}")
        self.max_episodes = max_episodes

    def _on_iteration_end(self, record: IterationRecord) -> bool:
        if record["episodes"] >= self.max_episodes:
            if self.verbose:
                print(f"Stopping training: {record['episodes']} episodes >= {self.max_episodes}")
            return False
        return True


class _CappedProgressBar(ProgressBarCallback):
    """SB3's progress bar over a count that a multi-task iteration, which never stops midway,
    may carry past the budget: the bar stops at its total instead of overshooting it."""

    unit = "it"

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total

    def _count(self) -> int:
        raise NotImplementedError

    def _on_training_start(self) -> None:
        from tqdm.rich import tqdm  # as SB3's bar; ProgressBarCallback has checked it is installed

        self.pbar = tqdm(total=self.total, initial=min(self._count(), self.total), unit=self.unit)

    def _on_step(self) -> bool:
        done = min(self._count(), self.total)
        if done > self.pbar.n:
            self.pbar.update(done - self.pbar.n)
        return True

    def _on_training_end(self) -> None:
        self._on_step()
        super()._on_training_end()


class EpisodeProgressBarCallback(_CappedProgressBar):
    """SB3's progress bar, counting finished episodes against an episode budget (what
    ``learn(progress_bar=True)`` shows when a :class:`StopTrainingOnEpisodes` sets the budget).

    A resumed run's bar starts at the episodes already done, so its rate and ETA are the
    resumed process's.

    :param max_episodes: the episode budget.
    """

    unit = "episodes"

    def __init__(self, max_episodes: int) -> None:
        super().__init__(max_episodes)
        self.max_episodes = max_episodes

    def _count(self) -> int:
        return self.model.num_episodes  # type: ignore[attr-defined]


class TimestepProgressBarCallback(_CappedProgressBar):
    """SB3's progress bar over this ``learn()``'s timesteps (what ``learn(progress_bar=True)``
    shows without an episode budget), stopping at the budget.

    :param total_timesteps: the steps this ``learn()`` may take.
    """

    unit = "steps"

    def _on_training_start(self) -> None:
        self._start = self.model.num_timesteps
        super()._on_training_start()

    def _count(self) -> int:
        return self.model.num_timesteps - self._start


class TaskEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` for one task of a :class:`~sb3_erp.MultiTaskPPO`.

    It is SB3's callback run on the task's view (``model.task_policy(task)``): the task's head,
    raw observations normalised with the task's statistics at the moment of the evaluation, and
    nothing of the training state touched, so it can fire at any step. Results are logged under
    ``eval/<task name>/...`` (``eval/<task name>/mean_reward``...), printed lines start with the
    task's name, and ``best_model_save_path`` receives the whole model when this task's mean
    reward improves. (SB3's own ``EvalCallback`` on a multi-task model is refused by ``learn``.)

    :param eval_env: an env of the task, *without* ``VecNormalize`` (e.g. from
        ``make_reacher_tasks(..., dofs=(d,))``): returns are the raw ones.
    :param task: the task, by index or name.
    :param kwargs: ``EvalCallback``'s arguments (``eval_freq``, ``n_eval_episodes``, ``best_model_save_path``...).
    """

    def __init__(self, eval_env: VecEnv, task: int | str, **kwargs: Any) -> None:
        super().__init__(eval_env, **kwargs)
        self.task = task

    def init_callback(self, model: Any) -> None:
        if not hasattr(model, "task_policy"):
            raise TypeError(f"TaskEvalCallback needs a MultiTaskPPO, got {type(model).__name__}")
        view = model.task_policy(self.task)
        self.task = view.task
        self.task_name = view.task_name
        self._raw_env = model.task_raw_env(self.task)
        super().init_callback(view)

    def _init_callback(self) -> None:
        # SB3 compares the eval env with the training env, which here carries the model's
        # wrappers (normalisation, episode sums): compare with the task's env as given instead,
        # a batched VecEnv being the stock one it stands in for (its ``stands_in_for``).
        raw = self._raw_env
        alike = raw is not None and (
            isinstance(raw, type(self.eval_env)) or isinstance(self.eval_env, getattr(raw, "stands_in_for", ()))
        )
        if alike:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
                super()._init_callback()
        else:
            super()._init_callback()

    def _on_step(self) -> bool:
        if self.verbose < 1 or not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return super()._on_step()
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            result = super()._on_step()
        for line in printed.getvalue().splitlines():
            print(f"[{self.task_name}] {line}")
        return result
