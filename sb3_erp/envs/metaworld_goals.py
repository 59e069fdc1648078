"""Which of a Meta-World task's goal variations an episode starts from.

Each MT benchmark task has 50 goal variations (``RandomTaskSelectWrapper.tasks``); a reset
draws one, as in training. A reset's options can name one instead (``{"goal": g}``, SB3's
``VecEnv.set_options``), which :class:`~sb3_erp.envs.metaworld.MetaWorldTask` and
:class:`~sb3_erp.envs.vec_metaworld.MetaWorldVecEnv` both honour, so an evaluation can run each
variation in turn (:func:`~sb3_erp.envs.metaworld.evaluate_success`'s ``goals="each"``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: What an evaluation's episodes start from: a goal variation drawn at every reset, as in
#: training (Meta-World's ``evaluation``), or each variation in turn (TOPPO's protocol: one
#: episode per benchmark goal).
GOALS = ("random", "each")


def goal_option(options: dict[str, Any], n_goals: int) -> int | None:
    """The goal variation a Meta-World reset's ``options`` ask for (``{"goal": g}``, an index
    into the task's ``n_goals`` variations), or ``None``: one drawn, as at every other reset.

    :param options: a reset's options (SB3: ``VecEnv.set_options``).
    :param n_goals: the task's goal variations (50 in the MT benchmarks).
    :raises ValueError: another key, or a goal that is not an index of a variation.
    """
    unknown = sorted(set(options) - {"goal"})
    if unknown:
        raise ValueError(f"a Meta-World reset takes the option 'goal' only, got {unknown}")
    goal = options.get("goal")
    if goal is None:
        return None
    if isinstance(goal, bool) or not isinstance(goal, (int, np.integer)) or not 0 <= goal < n_goals:
        raise ValueError(f"reset option goal must be an index of the task's {n_goals} goal variations, got {goal!r}")
    return int(goal)
