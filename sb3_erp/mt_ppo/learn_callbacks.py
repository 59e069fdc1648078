"""The callbacks of one ``learn()`` call: checked against the model, completed with the defaults
(a task selector, a progress bar), and the multi-task ones in the order they see each record."""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback, EventCallback

from sb3_erp.common.multitask.callbacks import (
    EpisodeProgressBarCallback,
    MultiTaskCallback,
    StopTrainingOnEpisodes,
    TaskEvalCallback,
    TimestepProgressBarCallback,
)
from sb3_erp.mt_ppo.task_selection import ERPCallback, TaskSelectionCallback


def iter_callbacks(callback: Any) -> Iterable[BaseCallback]:
    """Every callback in a tree of lists, ``CallbackList`` and ``EventCallback`` children."""
    if callback is None:
        return
    if isinstance(callback, (list, tuple)):
        for c in callback:
            yield from iter_callbacks(c)
        return
    yield callback
    if isinstance(callback, CallbackList):
        yield from iter_callbacks(callback.callbacks)
    if isinstance(callback, EventCallback):
        yield from iter_callbacks(callback.callback)


def completed(
    callback: Any, task_names: Sequence[str], progress_bar: bool, steps_left: int
) -> tuple[Any, bool, TaskSelectionCallback]:
    """``learn()``'s callbacks with what it adds: an :class:`~sb3_erp.ERPCallback` when no task
    selector is among them, and our progress bar for SB3's (episodes with an episode budget).

    :param callback: the callbacks given to ``learn()``.
    :param task_names: the model's tasks.
    :param progress_bar: whether ``learn()`` shows a progress bar.
    :param steps_left: the steps of this ``learn()``.
    :return: the callbacks for SB3's ``_init_callback``, its ``progress_bar`` argument, and the task selector.
    :raises ValueError: two selectors, or an SB3 ``EvalCallback`` on a model of several tasks.
    """
    every = list(iter_callbacks(callback))
    found = [c for c in every if isinstance(c, TaskSelectionCallback)]
    if len(found) > 1:
        raise ValueError(f"at most one task selection callback per learn() call, got {[type(c).__name__ for c in found]}")
    untargeted = [c for c in every if isinstance(c, EvalCallback) and not isinstance(c, TaskEvalCallback)]
    if untargeted and len(task_names) > 1:
        raise ValueError(
            f"{type(untargeted[0]).__name__} evaluates one policy, and this model has {len(task_names)} tasks "
            f"({list(task_names)}): use sb3_erp.TaskEvalCallback(eval_env, task=..., ...), one per task to evaluate"
        )
    extra: list[BaseCallback] = [] if found else [ERPCallback()]
    selector = found[0] if found else extra[0]
    budgets = [c.max_episodes for c in every if isinstance(c, StopTrainingOnEpisodes)]
    if progress_bar:
        # With an episode budget the bar counts episodes; either bar stops at its budget, which
        # the last iteration may pass (SB3's would show e.g. 20,480/20,000).
        extra.append(EpisodeProgressBarCallback(min(budgets)) if budgets else TimestepProgressBarCallback(steps_left))
        progress_bar = False
    if extra:
        callback = [*(callback if isinstance(callback, list) else [callback] if callback is not None else []), *extra]
    return callback, progress_bar, selector  # type: ignore[return-value]


def in_record_order(callback: BaseCallback) -> list[MultiTaskCallback]:
    """The multi-task callbacks among ``callback``'s, the task selector first, so the record every
    other callback sees carries its signal (ERP)."""
    found = [c for c in iter_callbacks(callback) if isinstance(c, MultiTaskCallback)]
    return sorted(found, key=lambda c: not isinstance(c, TaskSelectionCallback))


def warn_spent(callbacks: Sequence[MultiTaskCallback], num_episodes: int) -> bool:
    """Warn when an episode budget is spent before ``learn()`` starts; whether one is.

    :param callbacks: ``learn()``'s multi-task callbacks.
    :param num_episodes: the model's episodes so far.
    """
    spent = [c.max_episodes for c in callbacks if isinstance(c, StopTrainingOnEpisodes) and num_episodes >= c.max_episodes]
    if spent:
        warnings.warn(
            f"StopTrainingOnEpisodes({min(spent):,}) counts the model's episodes, and this model has run "
            f"{num_episodes:,} already: nothing to train. To train N more, pass "
            f"StopTrainingOnEpisodes(model.num_episodes + N).",
            stacklevel=3,
        )
    return bool(spent)
