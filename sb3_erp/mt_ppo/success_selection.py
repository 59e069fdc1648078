"""Task choice for task sets that report success (SB3's ``is_success``, as Meta-World's tasks do)."""

from __future__ import annotations

import numpy as np

from sb3_erp.common.multitask.record import IterationRecord
from sb3_erp.mt_ppo.task_selection import TaskSelectionCallback, least_squares_slope, record_has_no

SUCCESS_RULES = ("progress", "difficulty")
PRIORITIZATIONS = ("proportional", "rank")


def check_success_selection(
    window: int,
    rule: str,
    floor: float,
    solved_threshold: float,
    solved_rate: float,
    prioritization: str = "proportional",
    rank_temperature: float = 0.1,
    staleness: float = 0.0,
) -> None:
    """The settings of :class:`SuccessProgressCallback`.

    :raises ValueError: one out of its range, named first in the message.
    """
    if prioritization not in PRIORITIZATIONS:
        raise ValueError(f"prioritization must be one of {list(PRIORITIZATIONS)}, got {prioritization!r}")
    if not rank_temperature > 0:
        raise ValueError(f"rank_temperature must be > 0, got {rank_temperature}")
    if not 0 <= staleness <= 1:
        raise ValueError(f"staleness must be in [0, 1], got {staleness}")
    if window < 2:
        raise ValueError(f"window must be >= 2 (a slope needs two points), got {window}")
    if rule not in SUCCESS_RULES:
        raise ValueError(f"success_rule must be one of {list(SUCCESS_RULES)}, got {rule!r}")
    if not 0 <= floor <= 1:
        raise ValueError(f"floor must be in [0, 1], got {floor}")
    if not 0 < solved_threshold <= 1:
        raise ValueError(f"solved_threshold must be in (0, 1], got {solved_threshold}")
    if not 0 <= solved_rate <= 1:
        raise ValueError(f"solved_rate must be in [0, 1], got {solved_rate}")


class SuccessProgressCallback(TaskSelectionCallback):
    """Draw the next task from the success rates every task has recorded (scale-free: success is
    in [0, 1] whatever a task's reward).

    Each task's last ``window`` recorded success rates (training rollouts, and the evaluations of
    the main loop) give:

    * its *signal*: ``"progress"``, the absolute change of the least-squares line over those
      records (learning progress in either direction, TSCL's ``--abs``; forgetting counts), or
      ``"difficulty"``, one minus their mean (hard tasks first, as SMT's prioritisation); a task
      with fewer than two records has the largest signal, 1;
    * whether it is *solved*: their mean at least ``solved_threshold``.

    A solved task is drawn with probability ``solved_rate / N`` (N tasks; ``solved_rate`` 1: as
    often as uniform choice), kept in rotation so that what it shares is not forgotten, at a lower
    rate than a uniform choice gives it. The rest of the probability goes to the unsolved tasks:
    a share ``floor`` of it uniformly (no task starves), the remainder by their signals:

    * ``prioritization="proportional"``: in proportion to them (uniformly where every signal is 0);
    * ``"rank"``: PLR's rank prioritisation (Jiang et al., 2021), ``(1 / rank) ** (1 / rank_temperature)``
      normalised, rank 1 the largest signal (ties in task order), so only the order of the
      signals matters, not their size;

    and of that remainder a share ``staleness`` goes by PLR's staleness, in proportion to the
    iterations since each unsolved task last trained (a task never trained: since the first
    iteration), so that what has not been practised for a while comes back. With every task
    solved the choice is uniform.

    Draws come from the model's ``task_rng`` and everything is recomputed from ``model.history``,
    so a resumed run chooses as an uninterrupted one. The record's ``erp`` column keeps the paper's
    ERP (window 5); the last probabilities are in ``last_probabilities``.

    :param window: success records per task (at least 2).
    :param rule: ``"progress"`` or ``"difficulty"``.
    :param floor: share of the unsolved tasks' probability spread uniformly over them.
    :param solved_threshold: the mean success rate from which a task counts as solved.
    :param solved_rate: a solved task's probability times N.
    :param prioritization: ``"proportional"`` or ``"rank"`` (PLR's).
    :param rank_temperature: PLR's temperature beta of the rank prioritisation (its 0.1 default):
        smaller, nearer the single top-ranked task.
    :param staleness: PLR's rho, the share of the signal-driven probability that goes by staleness.
    :param verbose: verbosity.
    """

    def __init__(
        self,
        window: int = 5,
        rule: str = "progress",
        floor: float = 0.2,
        solved_threshold: float = 0.9,
        solved_rate: float = 0.25,
        prioritization: str = "proportional",
        rank_temperature: float = 0.1,
        staleness: float = 0.0,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose=verbose)  # the logged ERP is the paper's
        check_success_selection(
            window, rule, floor, solved_threshold, solved_rate, prioritization, rank_temperature, staleness
        )
        self.prioritization = prioritization
        self.rank_temperature = rank_temperature
        self.staleness = staleness
        self.success_window = window
        self.rule = rule
        self.floor = floor
        self.solved_threshold = solved_threshold
        self.solved_rate = solved_rate
        self.last_probabilities: list[float] | None = None

    def signals(self) -> tuple[np.ndarray, np.ndarray]:
        """Every task's signal and whether it is solved, from the model's history."""
        n = self.model.n_tasks
        signal, solved = np.ones(n), np.zeros(n, dtype=bool)
        for task in range(n):
            points = [
                (r["iteration"], r["success_rate"][task]) for r in self.model.history if r["success_rate"][task] is not None
            ]
            points = points[-self.success_window :]
            if len(points) < 2:
                if record_has_no(self.model.history, "success_rate", task):
                    raise ValueError(
                        f"SuccessProgressCallback: task {self.model.task_names[task]!r} records no success rate "
                        "(its env reports no is_success)"
                    )
                continue
            xs, ys = zip(*points)
            recent = float(np.mean(ys))
            solved[task] = recent >= self.solved_threshold
            if self.rule == "progress":
                signal[task] = abs(least_squares_slope(xs, ys)) * (xs[-1] - xs[0])
            else:
                signal[task] = 1.0 - recent
        return signal, solved

    def probabilities(self) -> np.ndarray:
        """The distribution the next task is drawn from (see the class)."""
        signal, solved = self.signals()
        n = len(signal)
        if solved.all():
            return np.full(n, 1.0 / n)
        p = np.where(solved, self.solved_rate / n, 0.0)
        unsolved = ~solved
        rest = 1.0 - p.sum()
        share = self._by_signal(signal[unsolved])
        if self.staleness > 0:
            share = (1.0 - self.staleness) * share + self.staleness * _proportional(self.stalenesses()[unsolved])
        p[unsolved] = rest * (self.floor / unsolved.sum() + (1.0 - self.floor) * share)
        return p

    def _by_signal(self, signal: np.ndarray) -> np.ndarray:
        if self.prioritization == "proportional":
            return _proportional(signal)
        ranks = np.empty(len(signal))
        ranks[np.argsort(-signal, kind="stable")] = np.arange(1, len(signal) + 1)
        return _proportional((1.0 / ranks) ** (1.0 / self.rank_temperature))

    def stalenesses(self) -> np.ndarray:
        """Every task's iterations since it last trained (PLR's staleness: 0 for the task trained
        last, the whole history for one never trained)."""
        history = self.model.history
        now = int(history[-1]["iteration"]) if history else 0
        last = np.zeros(self.model.n_tasks)
        for record in history:
            if record["task"] is not None:
                last[int(record["task"])] = record["iteration"]
        return now - last

    def select(self, record: IterationRecord) -> int:
        p = self.probabilities()
        self.last_probabilities = p.tolist()
        return int(self.model.task_rng.choice(len(p), p=p))


def _proportional(weights: np.ndarray) -> np.ndarray:
    """``weights`` normalised to sum to 1 (uniform where they sum to 0)."""
    total = weights.sum()
    return weights / total if total > 0 else np.full(len(weights), 1.0 / len(weights))
