"""The iteration record of :class:`~sb3_erp.MultiTaskPPO` (the type is
:class:`sb3_erp.common.record.IterationRecord`, which callbacks in ``common`` read too)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sb3_erp.common.record import ALONE, JUMPSTART, MAIN, IterationRecord

__all__ = ["ALONE", "JUMPSTART", "MAIN", "IterationRecord", "new_record"]


def new_record(model: Any, phase: str, task: int | None, stats: Sequence[dict[str, float | None] | None]) -> IterationRecord:
    """The record of the iteration ``model`` has just completed.

    :param model: the algorithm, after its iteration count was advanced (its counters are read).
    :param phase: :data:`JUMPSTART`, :data:`MAIN` or :data:`ALONE`.
    :param task: the task trained, ``None`` when every task trained (MTPPO).
    :param stats: each task's episode statistics of the iteration, ``None`` where the task was
        not run.
    """
    metrics = ("return", "return_norm", *model.episode_info_keys, "success_rate")
    return IterationRecord.from_stats(model.iteration, model.num_episodes, model.num_timesteps, phase, task, stats, metrics)
