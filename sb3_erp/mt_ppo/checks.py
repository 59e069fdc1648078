"""The checks of ``MultiTaskPPO``'s own settings, written once: the algorithm runs them when it is
built, and the harness's config runs them before anything is built (naming the file and key)."""

from __future__ import annotations

from collections.abc import Sequence


def resolve_jumpstart(jumpstart_iterations: int | None, shared: bool) -> int:
    """The jumpstart length: ``None`` is 20 (the paper), or 0 for a shared network (MTPPO has none).

    :param jumpstart_iterations: iterations per task, or ``None`` for the default.
    :param shared: the policy is one network for every task (``SharedMlpPolicy``).
    :raises ValueError: negative, or non-zero for a shared network.
    """
    if jumpstart_iterations is None:
        return 0 if shared else 20
    if jumpstart_iterations < 0:
        raise ValueError(f"jumpstart_iterations must be >= 0, got {jumpstart_iterations}")
    if shared and jumpstart_iterations:
        raise ValueError("SharedMlpPolicy trains every task every iteration: jumpstart_iterations must be 0")
    return jumpstart_iterations


def check_evaluation(eval_rollouts: int, eval_every: int) -> None:
    """The main loop's evaluation settings.

    :param eval_rollouts: rollouts per evaluated task.
    :param eval_every: main-loop iterations between evaluations.
    :raises ValueError: either below 1.
    """
    if eval_rollouts < 1:
        raise ValueError(f"eval_rollouts must be >= 1, got {eval_rollouts}")
    if eval_every < 1:
        raise ValueError(f"eval_every must be >= 1, got {eval_every}")


def check_batch_size(
    batch_size: int, n_steps: int, n_envs: Sequence[int], joint: bool, names: Sequence[str] | None = None
) -> None:
    """A minibatch fits in the rows one update samples: every task's rollout at once for a shared
    network (MTPPO's joint update), each task's own otherwise.

    :param batch_size: minibatch size.
    :param n_steps: rollout steps per env.
    :param n_envs: each task's envs (none for a model loaded without its envs: nothing to check).
    :param joint: one update samples every task's rollout (MTPPO).
    :param names: the tasks' names, for the message (default: their indices).
    :raises ValueError: the minibatch is larger than those rows (naming the task that is too small).
    """
    if joint and n_envs:
        rows = n_steps * sum(n_envs)
        if batch_size > rows:
            raise ValueError(
                f"batch_size must be at most the joint rollout of every task "
                f"(n_steps x the tasks' envs = {n_steps} x {sum(n_envs)} = {rows}), got {batch_size}"
            )
        return
    for k, envs in enumerate(n_envs):
        if batch_size > n_steps * envs:
            task = repr(names[k]) if names is not None else k
            rows = f"n_steps x n_envs = {n_steps} x {envs} = {n_steps * envs}"
            raise ValueError(f"batch_size must be at most a rollout of task {task} ({rows}), got {batch_size}")


def truncated_minibatch_warning(batch_size: int, rows: int, what: str) -> str | None:
    """SB3's warning of a short last minibatch, for the rows an update cuts into minibatches.

    SB3's ``PPO`` checks the first env it is given, which here is one task's: MTPPO's joint update
    samples every task's rollout at once, and a task may have its own number of envs.

    :param batch_size: minibatch size.
    :param rows: the rows one epoch of the update cuts into minibatches.
    :param what: what those rows are, named in the message.
    :return: the warning's text, or ``None`` when ``batch_size`` divides ``rows``.
    """
    if rows % batch_size == 0:
        return None
    full = rows // batch_size
    return (
        f"batch_size {batch_size} does not divide {what} ({rows} rows): every epoch ends with a "
        f"minibatch of {rows % batch_size} after {full} full one{'' if full == 1 else 's'}; "
        "a batch_size that divides it avoids the short one"
    )


def short_minibatch_message(
    batch_size: int, n_steps: int, n_envs: Sequence[int], names: Sequence[str], joint: bool, minibatch_sampling: str
) -> str | None:
    """The short-minibatch warning of a model, as SB3 warns: of the joint rollout for a shared
    network, of each task's own otherwise. Stratified minibatches are never short (the rows no
    full minibatch can hold sit out that epoch).

    :param batch_size: minibatch size.
    :param n_steps: rollout steps per env.
    :param n_envs: each task's envs (those of the tasks to check).
    :param names: those tasks' names, for the message.
    :param joint: one update samples every task's rollout (MTPPO).
    :param minibatch_sampling: ``mixed`` or ``stratified``.
    :return: the warning's text, or ``None``.
    """
    rows = [n_steps * envs for envs in n_envs]
    if minibatch_sampling == "stratified" or not rows:
        return None
    if joint:
        return truncated_minibatch_warning(batch_size, sum(rows), "the joint rollout of every task")
    short = [k for k, n in enumerate(rows) if n % batch_size]
    if not short:
        return None
    return truncated_minibatch_warning(batch_size, rows[short[0]], f"the rollout of task {names[short[0]]!r}")
