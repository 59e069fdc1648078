"""The iteration record: what a multi-task model's ``history`` holds for every iteration, and what
every ``MultiTaskCallback.on_iteration_end`` receives (a task selector sets each task's ERP in it).

It reads as the mapping it has always been (``record["task"]``, ``record["return"][k]``,
``record.get("distance")``), so callbacks and reports index it by the metric names of
``metrics.csv``; the fields are typed, and the one thing a callback may change is the ERP.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

#: The two phases of Algorithm 1, and an added task trained alone (``MultiTaskPPO.add_task``'s
#: progressive-network protocol).
JUMPSTART, MAIN, ALONE = "jumpstart", "main", "alone"
PHASES = (JUMPSTART, MAIN, ALONE)

#: The per-iteration counters and choices, before the per-task entries.
SCALAR_KEYS = ("iteration", "episodes", "timesteps", "phase", "task")


@dataclass
class IterationRecord(Mapping[str, Any]):
    """One iteration of a multi-task model.

    :param iteration: iterations completed, this one included.
    :param episodes: episodes completed across tasks.
    :param timesteps: environment steps taken across tasks.
    :param phase: :data:`JUMPSTART`, :data:`MAIN` or :data:`ALONE`.
    :param task: the task trained; ``None`` when every task trained (MTPPO).
    :param per_task: for each metric (``return``, ``return_norm``, the task set's episode info
        keys, ``success_rate``, ``erp``), one value per task, ``None`` where a task has none.
    """

    iteration: int
    episodes: int
    timesteps: int
    phase: str
    task: int | None
    per_task: dict[str, list[float | None]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.phase not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, got {self.phase!r}")
        sizes = {len(values) for values in self.per_task.values()}
        if len(sizes) > 1:
            raise ValueError(f"every per-task entry needs one value per task, got lengths {sorted(sizes)}")

    @classmethod
    def from_stats(
        cls,
        iteration: int,
        episodes: int,
        timesteps: int,
        phase: str,
        task: int | None,
        stats: Sequence[Mapping[str, float | None] | None],
        metrics: Sequence[str],
    ) -> IterationRecord:
        """The record of an iteration from each task's episode statistics (``None``: not run), ERP unset.

        :param iteration: iterations completed.
        :param episodes: episodes completed.
        :param timesteps: steps taken.
        :param phase: the iteration's phase.
        :param task: the task trained, or ``None``.
        :param stats: each task's statistics, keyed by ``metrics``.
        :param metrics: the per-task metrics to record.
        """
        per_task = {key: [s[key] if s is not None else None for s in stats] for key in metrics}
        per_task["erp"] = [None] * len(stats)
        return cls(iteration, episodes, timesteps, phase, task, per_task)

    @classmethod
    def from_mapping(cls, record: Mapping[str, Any]) -> IterationRecord:
        """A record from its mapping form (histories saved before records were typed).

        :param record: the mapping.
        """
        if isinstance(record, IterationRecord):
            return record
        per_task = {k: list(v) for k, v in record.items() if k not in SCALAR_KEYS}
        return cls(*(record[k] for k in SCALAR_KEYS), per_task=per_task)

    def set_erp(self, values: Sequence[float | None]) -> None:
        """Each task's ERP (what a task selector computed at this iteration's end).

        :param values: one value per task.
        """
        if len(values) != len(self.per_task["erp"]):
            raise ValueError(f"one ERP per task: expected {len(self.per_task['erp'])}, got {len(values)}")
        self.per_task["erp"] = list(values)

    def with_tasks(self, n_tasks: int) -> IterationRecord:
        """This record for a model of ``n_tasks`` tasks: ``None`` for the tasks added since.

        :param n_tasks: at least the record's number of tasks.
        """
        have = len(self.per_task["erp"]) if "erp" in self.per_task else 0
        if n_tasks < have:
            raise ValueError(f"a record of {have} tasks cannot shrink to {n_tasks}")
        per_task = {k: [*v, *([None] * (n_tasks - have))] for k, v in self.per_task.items()}
        return IterationRecord(self.iteration, self.episodes, self.timesteps, self.phase, self.task, per_task)

    def __getitem__(self, key: str) -> Any:
        if key in SCALAR_KEYS:
            return getattr(self, key)
        return self.per_task[key]

    def __iter__(self) -> Iterator[str]:
        yield from SCALAR_KEYS
        yield from self.per_task

    def __len__(self) -> int:
        return len(SCALAR_KEYS) + len(self.per_task)
