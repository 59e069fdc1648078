"""The paper's evaluation metrics, one CSV row per iteration, and the best policies as they come.

Per iteration and task (means over that iteration's episodes, raw units):

* ``return``: episodic return, the raw sum of rewards (higher is better);
* one column per step-info key the task set records (``MultiTaskPPO.episode_info_keys``); the
  reachers' are ``distance`` (fingertip-to-target distance at the episode's last step, in metres)
  and ``path_deviation`` (fingertip path length minus the straight line from its start to the
  goal, m).

``best_*`` is the best value so far (max return, min distance, min deviation) of that task, the
paper's reporting ("we save the best policies obtained up to that iteration"), and ``mean/best_*``
its average over tasks, the figure Table I reports. A key of no known direction
(:data:`HIGHER_IS_BETTER`, or ``MetricsCallback``'s ``higher_is_better``) gets no best columns.
"""

from __future__ import annotations

import csv
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_erp.common.checkpoint import atomic_save
from sb3_erp.common.multitask.callbacks import MultiTaskCallback
from sb3_erp.common.multitask.record import IterationRecord

#: The reachers' metrics (the paper's), the columns of their ``metrics.csv`` files.
METRICS = ("return", "distance", "path_deviation")
#: Success rate per iteration, where the tasks' envs report SB3's ``is_success`` at episode ends.
SUCCESS = "success_rate"
#: For each metric, whether larger is better.
HIGHER_IS_BETTER = {"return": True, "distance": False, "path_deviation": False, SUCCESS: True}
RECORD_COLUMNS = ("iteration", "episodes", "timesteps", "phase", "task")


def has_success(records: Sequence[dict[str, Any]]) -> bool:
    """Whether any record holds a success rate (some task's env reports ``is_success``)."""
    return any(v is not None for r in records for v in (r.get(SUCCESS) or ()))


def metric_columns(
    task_names: Sequence[str],
    success: bool = False,
    metrics: Sequence[str] = METRICS,
    higher_is_better: Mapping[str, bool] = HIGHER_IS_BETTER,
) -> list[str]:
    """The columns of ``metrics.csv`` for these tasks, in order (success columns last, and only
    with ``success``: runs whose envs never report ``is_success`` keep the columns they always had).

    :param task_names: the tasks, in the model's order.
    :param success: whether to write success rates.
    :param metrics: ``"return"`` and the recorded step-info keys.
    :param higher_is_better: each metric's direction; metrics without one get no best columns.
    """
    ranked = [m for m in metrics if m in higher_is_better]
    columns = list(RECORD_COLUMNS)
    for name in task_names:
        columns += [f"{name}/{m}" for m in metrics]
        columns += [f"{name}/best_{m}" for m in ranked]
        columns.append(f"{name}/erp")
    columns += [f"mean/best_{m}" for m in ranked]
    if success:
        for name in task_names:
            columns += [f"{name}/{SUCCESS}", f"{name}/best_{SUCCESS}"]
        columns.append(f"mean/best_{SUCCESS}")
    return columns


class MetricRows:
    """Turns iteration records into ``metrics.csv`` rows, tracking each task's best values so far.

    :param task_names: the tasks, in the model's order.
    :param success: whether to write success rates (see :func:`metric_columns`).
    :param metrics: ``"return"`` and the recorded step-info keys (default: the reachers').
    :param higher_is_better: each metric's direction (see :func:`metric_columns`).
    """

    def __init__(
        self,
        task_names: Sequence[str],
        success: bool = False,
        metrics: Sequence[str] = METRICS,
        higher_is_better: Mapping[str, bool] = HIGHER_IS_BETTER,
    ) -> None:
        self.task_names = list(task_names)
        self.success = success
        self.metrics = list(metrics)
        self.higher_is_better = dict(higher_is_better)
        self.columns = metric_columns(self.task_names, success, self.metrics, self.higher_is_better)
        self.best: dict[tuple[int, str], float] = {}

    def row(self, record: dict[str, Any]) -> dict[str, Any]:
        """The row of ``record``; updates the running bests."""
        row: dict[str, Any] = {key: record[key] for key in RECORD_COLUMNS}
        row["task"] = "all" if record["task"] is None else self.task_names[record["task"]]
        metrics = [*self.metrics, SUCCESS] if self.success else self.metrics
        ranked = [m for m in metrics if m in self.higher_is_better]
        for k, name in enumerate(self.task_names):
            for m in metrics:
                value = (record.get(m) or [None] * len(self.task_names))[k]
                row[f"{name}/{m}"] = value
                if m not in self.higher_is_better:
                    continue
                old = self.best.get((k, m))
                if value is not None and (old is None or (value > old if self.higher_is_better[m] else value < old)):
                    self.best[(k, m)] = value
                row[f"{name}/best_{m}"] = self.best.get((k, m))
            row[f"{name}/erp"] = record["erp"][k]
        for m in ranked:
            values = [self.best.get((k, m)) for k in range(len(self.task_names))]
            row[f"mean/best_{m}"] = float(np.mean(values)) if all(v is not None for v in values) else None
        return row


class MetricsCallback(MultiTaskCallback):
    """Write ``metrics.csv`` (one row per iteration) and save each task's best model by return.

    The file is rewritten from ``model.history`` when training starts (so a resumed run continues
    it exactly) and then appended to, one flushed row per iteration.

    :param path: the CSV file.
    :param best_model_dir: folder for ``<task>.zip``, the whole model at that task's best return
        (laterals make a task's policy depend on every module); ``None`` to save none.
    :param snapshot_episodes: episode counts at which the best models are copied to
        ``best_at_<N>/`` beside ``best_model_dir`` (what Figure 5 draws at, e.g., 80K episodes).
    :param higher_is_better: directions of the task set's step-info metrics beyond
        :data:`HIGHER_IS_BETTER`'s, for their best columns.
    :param verbose: verbosity.
    """

    def __init__(
        self,
        path: str | Path,
        best_model_dir: str | Path | None = None,
        snapshot_episodes: Sequence[int] = (),
        higher_is_better: Mapping[str, bool] | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.higher_is_better = {**HIGHER_IS_BETTER, **(higher_is_better or {})}
        self.path = Path(path)
        self.best_model_dir = Path(best_model_dir) if best_model_dir is not None else None
        self.snapshot_episodes = sorted(snapshot_episodes)
        self._file: Any = None
        self._writer: csv.DictWriter | None = None
        self._rows: MetricRows | None = None

    def _on_training_start(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.best_model_dir is not None:
            self.best_model_dir.mkdir(parents=True, exist_ok=True)
        self._rewrite(has_success(self.model.history), self.model.history)

    def _rewrite(self, success: bool, records: Sequence[dict[str, Any]]) -> None:
        """Write the file afresh: the header, then the rows of ``records``."""
        if self._file is not None:
            self._file.close()
        metrics = ("return", *self.model.episode_info_keys)
        self._rows = MetricRows(self.model.task_names, success, metrics, self.higher_is_better)
        self._file = open(self.path, "w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=self._rows.columns)
        self._writer.writeheader()
        self._writer.writerows(self._rows.row(record) for record in records)
        self._file.flush()

    def _on_iteration_end(self, record: IterationRecord) -> bool:
        assert self._writer is not None and self._rows is not None
        if not self._rows.success and has_success([record]):
            # The first success reported: the file gains its success columns (earlier rows rewritten once).
            self._rewrite(True, self.model.history[:-1])
        assert self._writer is not None and self._rows is not None
        previous_best = {k: self._rows.best.get((k, "return")) for k in range(self.model.n_tasks)}
        self._writer.writerow(self._rows.row(record))
        self._file.flush()
        if self.best_model_dir is not None:
            for k, name in enumerate(self.model.task_names):
                if self._rows.best.get((k, "return")) != previous_best[k]:
                    atomic_save(self.model, self.best_model_dir / f"{name}.zip")
            history = self.model.history
            before = history[-2]["episodes"] if len(history) > 1 else 0
            for n in self.snapshot_episodes:
                if before < n <= record["episodes"]:
                    snapshot = self.best_model_dir.with_name(f"best_at_{n}")
                    shutil.rmtree(snapshot, ignore_errors=True)
                    shutil.copytree(self.best_model_dir, snapshot)
        return True

    def _on_training_end(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """Read a ``metrics.csv`` (or a gzipped ``metrics.csv.gz`` record) back, numbers as floats
    and blanks as ``None``."""
    import gzip

    rows = []
    with gzip.open(path, "rt", newline="") if str(path).endswith(".gz") else open(path, newline="") as f:
        for raw in csv.DictReader(f):
            row: dict[str, Any] = {}
            for key, value in raw.items():
                if key in ("phase", "task"):
                    row[key] = value
                elif value == "":
                    row[key] = None
                else:
                    row[key] = float(value)
            rows.append(row)
    return rows
