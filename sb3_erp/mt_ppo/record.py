"""The iteration record: what ``MultiTaskPPO.history`` holds for every iteration, and what every
``MultiTaskCallback.on_iteration_end`` receives (a task selector adds each task's ERP to it)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

#: The two phases of Algorithm 1.
JUMPSTART, MAIN = "jumpstart", "main"


def new_record(model: Any, phase: str, task: int | None, stats: Sequence[dict[str, float | None] | None]) -> dict[str, Any]:
    """The record of the iteration ``model`` has just completed.

    :param model: the algorithm, after its iteration count was advanced (its counters are read).
    :param phase: :data:`JUMPSTART` or :data:`MAIN`.
    :param task: the task trained, ``None`` when every task trained (MTPPO).
    :param stats: each task's episode statistics of the iteration, ``None`` where the task was
        not run.
    """
    record: dict[str, Any] = {
        "iteration": model.iteration,
        "episodes": model.num_episodes,
        "timesteps": model.num_timesteps,
        "phase": phase,
        "task": task,
    }
    for key in ("return", "return_norm", *model.episode_info_keys, "success_rate"):
        record[key] = [s[key] if s is not None else None for s in stats]
    record["erp"] = [None] * len(stats)
    return record
