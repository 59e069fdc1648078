"""Task selection: the callbacks that choose the next task of :class:`~sb3_erp.MultiTaskPPO`'s
main loop (ERP, random, round robin, scripted, TSCL's teachers).

A task selection callback only *requests* the next task (``model.request_task``); the algorithm
applies the request before the next rollout, so a switch can never land between a rollout and
its update. Each recomputes what it needs from ``model.history`` and draws from
``model.task_rng``, so a resumed run chooses exactly as an uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from sb3_erp.common.multitask.callbacks import MultiTaskCallback
from sb3_erp.common.multitask.record import IterationRecord

#: What a progress signal is fitted to: the normalised returns (the paper), the raw ones, the raw
#: ones in units of each task's own recent spread (scale-free across tasks and against a growing
#: reward normaliser), or the success rate (for envs that report ``is_success``).
RETURN_KINDS = ("normalized", "raw", "scaled", "success")
#: Recorded values per task whose sample std is the ``"scaled"`` signal's unit, in ERP windows.
SPREAD_WINDOWS = 10
_SCORE_KEYS = {"normalized": "return_norm", "raw": "return", "scaled": "return", "success": "success_rate"}


def score_key(returns: str) -> str:
    """The record key a progress signal of kind ``returns`` (:data:`RETURN_KINDS`) reads."""
    return _SCORE_KEYS[returns]


SELECTIONS = ("argmax", "softmax", "epsilon")


def least_squares_slope(x: Sequence[float], y: Sequence[float]) -> float:
    """Slope of the least-squares line through ``(x, y)`` (the paper's Eq. 2).

    :param x: abscissae (iteration indices); at least two distinct values.
    :param y: ordinates (average episodic returns).
    """
    x_arr, y_arr = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    w = len(x_arr)
    denominator = w * np.sum(x_arr**2) - np.sum(x_arr) ** 2
    if w < 2 or denominator == 0:
        raise ValueError(f"a slope needs at least two distinct abscissae, got {list(x)}")
    return float((w * np.sum(x_arr * y_arr) - np.sum(x_arr) * np.sum(y_arr)) / denominator)


def choose(values: Sequence[float], selection: str, rng: np.random.Generator, temperature: float, epsilon: float) -> int:
    """A task index from per-task progress ``values`` by one of :data:`SELECTIONS`.

    ``"argmax"``: the largest (ties to the lowest index; no random draw). ``"softmax"``: a draw
    from the Boltzmann distribution ``exp(v / temperature)``. ``"epsilon"``: with probability
    ``epsilon`` a uniformly random task, else the argmax (the same distribution as TSCL's
    epsilon-greedy policy, ``(1 - epsilon) * onehot + epsilon / N``).

    :param values: one value per task.
    :param selection: ``"argmax"``, ``"softmax"`` or ``"epsilon"``.
    :param rng: the generator of the draws (the model's ``task_rng``, saved with checkpoints).
    :param temperature: softmax temperature, in the values' units.
    :param epsilon: exploration probability of ``"epsilon"``.
    """
    values_arr = np.asarray(values, dtype=np.float64)
    if selection == "softmax":
        logits = (values_arr - values_arr.max()) / temperature
        p = np.exp(logits) / np.exp(logits).sum()
        return int(rng.choice(len(values_arr), p=p))
    if selection == "epsilon" and rng.random() < epsilon:
        return int(rng.integers(len(values_arr)))
    return int(np.argmax(values_arr))


def check_selection(selection: str, temperature: float, epsilon: float) -> None:
    """How scores become a choice: ``selection`` and its parameters.

    :param selection: argmax, softmax or epsilon.
    :param temperature: softmax temperature.
    :param epsilon: the epsilon-greedy probability of a uniform choice.
    :raises ValueError: an unknown selection or a parameter out of range.
    """
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    if not 0 <= epsilon <= 1:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")


def check_progress_signal(window: int, returns: str) -> None:
    """The ERP signal's settings: a slope over ``window`` iterations of ``returns`` returns.

    :param window: iterations in the least-squares slope.
    :param returns: one of :data:`RETURN_KINDS`.
    :raises ValueError: a window of fewer than two points, or an unknown kind of return.
    """
    if window < 2:
        raise ValueError(f"window must be >= 2 (a slope needs two points), got {window}")
    if returns not in RETURN_KINDS:
        raise ValueError(f"returns must be one of {RETURN_KINDS}, got {returns!r}")


def check_teacher_alpha(alpha: float) -> None:
    """TSCL Online's step size.

    :param alpha: the step.
    :raises ValueError: outside (0, 1].
    """
    if not 0 < alpha <= 1:
        raise ValueError(f"alpha must be in (0, 1], got {alpha}")


def jumpstart_shortfall(jumpstart_iterations: int, window: int, needs_window: bool, selector: str) -> str | None:
    """Why a selector's first main-loop choices will not be its rule's, or ``None``: one that fits
    slopes to ``window`` returns of every task (ERP) needs a jumpstart of at least ``window``
    iterations per task to have them; others need none. ``MultiTaskPPO.learn`` warns with it
    (the command line's runs too, as they call it).

    :param jumpstart_iterations: iterations per task in the jumpstart.
    :param window: the selector's window.
    :param needs_window: whether the selector needs every task's window at the main loop's start.
    :param selector: the selector, named in the message.
    """
    if not needs_window or jumpstart_iterations >= window:
        return None
    return (
        f"jumpstart_iterations ({jumpstart_iterations}) is shorter than {selector}'s window ({window}): its choice "
        f"fits a slope to {window} returns of every task, so until every task has them it picks at random among "
        f"those without one. For the rule from the first choice, give jumpstart_iterations >= {window} or a "
        f"smaller window"
    )


def main_loop_scores(model: Any, key: str) -> tuple[list[int], np.ndarray, np.ndarray]:
    """The iterations of the main loop so far, every task's score there (``key`` of the
    records), and the score each task had before the main loop (its last jumpstart record).

    :param model: the multi-task model (its ``history``).
    :param key: ``"return_norm"`` or ``"return"``.
    """
    last = [np.nan] * model.n_tasks
    iterations, scores = [], []
    for record in model.history:
        values = record[key]
        if record["phase"] == "main":
            iterations.append(record["iteration"])
            scores.append([np.nan if v is None else v for v in values])
        elif not iterations:
            last = [v if v is not None else old for v, old in zip(values, last)]
    return iterations, np.array(scores, dtype=np.float64).reshape(-1, model.n_tasks), np.array(last, dtype=np.float64)


def record_has_no(history: Sequence[IterationRecord], key: str, task: int) -> bool:
    """Whether a main-loop iteration has started and ``task`` has no ``key`` value anywhere."""
    return any(r["phase"] == "main" for r in history) and all(r[key][task] is None for r in history)


class TaskSelectionCallback(MultiTaskCallback):
    """Base class of task choosers. Computes every task's ERP (for the record and the logs) and
    requests the task returned by :meth:`select`. One per ``learn`` call.

    ERP of task m is the least-squares slope of its last ``window`` recorded average episodic
    returns against the iterations at which they were recorded. In the main loop every task is
    recorded at every iteration, so this is the paper's Eq. 2; after the jumpstart, the iterations
    of a task's own jumpstart block are used. ERP is ``None`` while fewer than ``window`` returns exist.

    :param window: number of recent returns the slope is fitted to (the paper: 5); at least 2.
    :param returns: fit to ``"normalized"`` returns (sum of the normalised, clipped rewards, as the
        paper), ``"raw"`` ones, ``"scaled"`` (the raw slope over the sample std of the task's last
        ``10 * window`` recorded raw returns: scale-free across tasks and unmoved by a reward
        normaliser's growing scale) or ``"success"`` (the success rate, for envs reporting
        ``is_success``).
    :param absolute: use the absolute value of the slope (a "soft" reading of the paper's ERP that
        also favours tasks whose return falls); default ``False``, the plain slope.
    :param verbose: verbosity.
    """

    #: Whether the first main-loop choice needs ``window`` returns of every task (:func:`jumpstart_shortfall`).
    needs_window: ClassVar[bool] = False

    def __init__(self, window: int = 5, returns: str = "normalized", absolute: bool = False, verbose: int = 0) -> None:
        super().__init__(verbose)
        check_progress_signal(window, returns)
        self.window = window
        self.returns = returns
        self.absolute = absolute

    def erp(self) -> list[float | None]:
        """Every task's ERP from the model's history."""
        key = score_key(self.returns)
        # "scaled": the slope in units of the sample std of the task's last SPREAD_WINDOWS windows
        # of recorded raw returns (its own recent spread, whatever its reward scale).
        keep = self.window * SPREAD_WINDOWS if self.returns == "scaled" else self.window
        values: list[float | None] = []
        for task in range(self.model.n_tasks):
            xs: list[int] = []
            ys: list[float] = []
            for record in reversed(self.model.history):
                value = record[key][task]
                if value is not None:
                    xs.append(record["iteration"])
                    ys.append(value)
                    if len(xs) == keep:
                        break
            if len(xs) < self.window:
                if self.returns == "success" and record_has_no(self.model.history, key, task):
                    raise ValueError(
                        f"erp_returns 'success': task {self.model.task_names[task]!r} records no success rate "
                        "(its env reports no is_success)"
                    )
                values.append(None)
                continue
            slope = least_squares_slope(xs[self.window - 1 :: -1], ys[self.window - 1 :: -1])
            if self.returns == "scaled":
                spread = float(np.std(ys, ddof=1))
                slope = slope / spread if spread > 0 else 0.0
            values.append(abs(slope) if self.absolute else slope)
        return values

    def _on_iteration_end(self, record: IterationRecord) -> bool:
        record.set_erp(self.erp())
        if record["task"] is not None:  # None: every task trained (MTPPO), no choice
            self.model.request_task(self.select(record))
        return True

    def select(self, record: IterationRecord) -> int:
        """The next task to train, given the record of the iteration just finished (with ``erp``)."""
        raise NotImplementedError


class ERPCallback(TaskSelectionCallback):
    """Choose the task with the largest Episodic Return Progress (the paper's ERP-BPNN).

    :param window: returns per slope (the paper: 5).
    :param selection: ``"argmax"`` (the paper; ties go to the lowest index), ``"softmax"``
        (Boltzmann over ERP with ``temperature``) or ``"epsilon"`` (argmax, but a uniformly random
        task with probability ``epsilon``).
    :param temperature: softmax temperature, in return units per iteration.
    :param epsilon: exploration probability of ``"epsilon"``.
    :param returns: what the slope is fitted to, one of :data:`RETURN_KINDS` (the paper: ``"normalized"``).
    :param absolute: use ``|slope|``.
    :param verbose: verbosity.
    """

    needs_window = True

    def __init__(
        self,
        window: int = 5,
        selection: str = "argmax",
        temperature: float = 1.0,
        epsilon: float = 0.1,
        returns: str = "normalized",
        absolute: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(window=window, returns=returns, absolute=absolute, verbose=verbose)
        check_selection(selection, temperature, epsilon)
        self.selection = selection
        self.temperature = temperature
        self.epsilon = epsilon

    def select(self, record: IterationRecord) -> int:
        erp = record["erp"]
        missing = [task for task, value in enumerate(erp) if value is None]
        if missing:
            # A jumpstart shorter than the window (learn warns: jumpstart_shortfall).
            return int(self.model.task_rng.choice(missing))
        return choose(erp, self.selection, self.model.task_rng, self.temperature, self.epsilon)


class RandomTaskCallback(TaskSelectionCallback):
    """Choose the next task uniformly at random (RANDOM-BPNN, RANDOM-MLP); ERP is still logged.

    :param window: returns per logged ERP slope.
    :param returns: returns the logged ERP is fitted to.
    :param verbose: verbosity.
    """

    def __init__(self, window: int = 5, returns: str = "normalized", verbose: int = 0) -> None:
        super().__init__(window=window, returns=returns, verbose=verbose)

    def select(self, record: IterationRecord) -> int:
        return int(self.model.task_rng.integers(self.model.n_tasks))


class ScriptedTaskCallback(TaskSelectionCallback):
    """Train the tasks of a fixed sequence in turn after the jumpstart (cycling), e.g. a curriculum.

    :param tasks: task indices, in order: the first is trained in the first main-loop iteration.
    :param verbose: verbosity.
    """

    def __init__(self, tasks: Sequence[int], verbose: int = 0) -> None:
        super().__init__(verbose=verbose)
        if len(tasks) == 0:
            raise ValueError("tasks must not be empty")
        self.tasks = list(tasks)

    def select(self, record: IterationRecord) -> int:
        main_iterations_done = sum(r["phase"] == "main" for r in self.model.history)
        return self.tasks[main_iterations_done % len(self.tasks)]


class RoundRobinTaskCallback(TaskSelectionCallback):
    """Train the tasks in turn after the jumpstart, ``(last trained + 1) mod N`` (garage's
    ``round_robin_strategy``); ERP is still logged.

    :param window: returns per logged ERP slope.
    :param returns: returns the logged ERP is fitted to.
    :param verbose: verbosity.
    """

    def __init__(self, window: int = 5, returns: str = "normalized", verbose: int = 0) -> None:
        super().__init__(window=window, returns=returns, verbose=verbose)

    def select(self, record: IterationRecord) -> int:
        return (record["task"] + 1) % self.model.n_tasks


class _TeacherCallback(TaskSelectionCallback):
    """What the TSCL teachers share: a per-task progress signal computed from every task's
    recorded scores ``r_t^(m)`` (the average episodic return of task m at main-loop iteration t,
    every task being recorded at every iteration, as TSCL's teacher sees every task's score),
    and a policy on top (:func:`choose`: TSCL's epsilon-greedy by default). The record's
    ``erp`` column keeps the paper's ERP (window 5), for comparison with the other methods; the
    teacher's own signal is in ``self.last_signal``.

    Everything is recomputed from ``model.history``, and draws come from ``model.task_rng``, so a
    resumed run chooses exactly as an uninterrupted one.
    """

    def __init__(
        self,
        window: int,
        selection: str,
        temperature: float,
        epsilon: float,
        returns: str,
        absolute: bool,
        verbose: int,
    ) -> None:
        super().__init__(window=5, returns=returns, verbose=verbose)  # the logged ERP is the paper's
        if returns == "scaled":
            raise ValueError("returns 'scaled' is ERP's signal; the TSCL teachers take 'normalized', 'raw' or 'success'")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        check_selection(selection, temperature, epsilon)
        self.teacher_window = window
        self.selection = selection
        self.temperature = temperature
        self.epsilon = epsilon
        self.teacher_absolute = absolute
        self.last_signal: list[float] | None = None

    def signal(self) -> np.ndarray:
        """The teacher's per-task progress signal after the last recorded iteration."""
        raise NotImplementedError

    def select(self, record: IterationRecord) -> int:
        values = self.signal()
        if self.teacher_absolute:
            values = np.abs(values)
        self.last_signal = values.tolist()
        return choose(values, self.selection, self.model.task_rng, self.temperature, self.epsilon)

    def _changes(self) -> np.ndarray:
        """Score changes ``r_t^(m) - r_{t-1}^(m)`` of every main-loop iteration (the first one
        relative to each task's last jumpstart score: TSCL's start from 0 would count a task's
        whole return as progress)."""
        _, scores, before = main_loop_scores(self.model, score_key(self.returns))
        if len(scores) == 0:
            return np.zeros((0, self.model.n_tasks))
        previous = np.vstack([before[None, :], scores[:-1]])
        return np.nan_to_num(scores - previous)  # TSCL's safeguard for a task never scored


class TSCLOnlineCallback(_TeacherCallback):
    """TSCL's *Online* teacher (Matiisen et al. 2017, Algorithm 1): an exponential moving average
    of each task's score change, ``Q_m <- Q_m + alpha (r_t^(m) - r_{t-1}^(m) - Q_m)``, ``Q = 0``
    when the main loop starts; the task is chosen from ``Q`` (``|Q|`` with ``absolute``).

    :param alpha: the moving average's step (TSCL: 0.1).
    :param selection: the policy on ``Q`` (TSCL: epsilon-greedy).
    :param temperature: softmax temperature.
    :param epsilon: epsilon-greedy's exploration probability (TSCL: 0.1).
    :param returns: ``"normalized"`` (as ERP), ``"raw"`` returns or ``"success"`` rates as scores.
    :param absolute: choose from ``|Q|`` (TSCL's ``--abs``: forgetting counts as progress).
    :param verbose: verbosity.
    """

    def __init__(
        self,
        alpha: float = 0.1,
        selection: str = "epsilon",
        temperature: float = 1.0,
        epsilon: float = 0.1,
        returns: str = "normalized",
        absolute: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(1, selection, temperature, epsilon, returns, absolute, verbose)
        check_teacher_alpha(alpha)
        self.alpha = alpha

    def signal(self) -> np.ndarray:
        q = np.zeros(self.model.n_tasks)
        for change in self._changes():
            q += self.alpha * (change - q)
        return q


class TSCLWindowCallback(_TeacherCallback):
    """TSCL's *Window* teacher: for each task, the least-squares slope of its last ``window``
    scores ``r_t^(m)`` against the iterations ``t`` at which they were recorded (the paper's
    Eq. 2 with TSCL's window, 10, and its policy, epsilon-greedy); a task with fewer than two
    scores gets slope 1, as in TSCL.

    :param window: scores per slope (TSCL: 10).
    :param selection: the policy on the slopes (TSCL: epsilon-greedy).
    :param temperature: softmax temperature.
    :param epsilon: epsilon-greedy's exploration probability (TSCL: 0.1).
    :param returns: ``"normalized"``, ``"raw"`` returns or ``"success"`` rates as scores.
    :param absolute: choose from ``|slope|``.
    :param verbose: verbosity.
    """

    def __init__(
        self,
        window: int = 10,
        selection: str = "epsilon",
        temperature: float = 1.0,
        epsilon: float = 0.1,
        returns: str = "normalized",
        absolute: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(window, selection, temperature, epsilon, returns, absolute, verbose)

    def signal(self) -> np.ndarray:
        key = score_key(self.returns)
        slopes = []
        for task in range(self.model.n_tasks):
            points: list[tuple[int, float]] = []
            for record in reversed(self.model.history):
                if record[key][task] is not None:
                    points.append((record["iteration"], record[key][task]))
                    if len(points) == self.teacher_window:
                        break
            slopes.append(least_squares_slope(*zip(*points[::-1])) if len(points) > 1 else 1.0)
        return np.array(slopes)


class TSCLSamplingCallback(_TeacherCallback):
    """TSCL's *Sampling* teacher (Thompson sampling): keep the last ``window`` score changes
    ``r_t^(m) - r_{t-1}^(m)`` of every task; for each task draw one of its recorded changes
    uniformly (from ``model.task_rng``) and pick the task with the largest draw, epsilon-greedy
    on top as TSCL's ``ThompsonPolicy``. Before any change is recorded every task draws 1.

    :param window: changes kept per task (TSCL: 10).
    :param epsilon: exploration probability (TSCL: 0.1).
    :param returns: ``"normalized"``, ``"raw"`` returns or ``"success"`` rates as scores.
    :param absolute: compare ``|draw|``.
    :param verbose: verbosity.
    """

    def __init__(
        self, window: int = 10, epsilon: float = 0.1, returns: str = "normalized", absolute: bool = False, verbose: int = 0
    ) -> None:
        super().__init__(window, "epsilon", 1.0, epsilon, returns, absolute, verbose)

    def signal(self) -> np.ndarray:
        recent = self._changes()[-self.teacher_window :]
        if len(recent) == 0:
            return np.ones(self.model.n_tasks)
        rng = self.model.task_rng
        return np.array([recent[rng.integers(len(recent)), task] for task in range(self.model.n_tasks)])
