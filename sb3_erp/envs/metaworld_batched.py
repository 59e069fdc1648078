"""One step of every copy of a Meta-World task at once, with each copy's own results to the bit.

A copy's step in :mod:`sb3_erp.envs.metaworld_fast` still pays numpy's per-call overhead on
3-element arrays: the hand, the claws, the observation's halves, the clip. :class:`CopiesStep`
runs the physics copy by copy (each copy has its own ``MjData``), then builds the observations
of all copies as one array, with the same elementwise operations in the same order, and asks
each copy's reward code (or a task's batched reward, :mod:`sb3_erp.envs.metaworld_rewards`) for
the rest.

Where the bits could depend on the machine it checks, once, rather than assumes: the norm of a
vector is ``sqrt(x.dot(x))`` in metaworld, and numpy's dot of two or three numbers is summed in
order on the BLAS builds seen so far; if this one sums otherwise the observations' rows go
through ``dot`` and the rewards are each copy's own.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import mujoco
import numpy as np

from sb3_erp.common.multitask.vec_env import clip_ufunc
from sb3_erp.envs.metaworld_fast import place_objects

#: A task's batched reward: ``(envs, observations, actions) -> (rewards, infos)``, each copy's
#: reward and info exactly as its ``evaluate_state`` gives them.
BatchedReward = Callable[[Sequence[Any], np.ndarray, np.ndarray], tuple[Sequence[Any], list[dict[str, Any]]]]
#: A task's batched objects: ``(envs, curr)`` writes every copy's object positions and
#: quaternions into its row of ``curr`` (observations without the goal), as its
#: ``_get_pos_objects`` and ``_get_quat_objects`` would.
ObjectRows = Callable[[Sequence[Any], np.ndarray], None]


@functools.cache
def dot_sums_in_order() -> bool:
    """Whether numpy's dot of two or three float64 numbers is their products summed in order
    (no fused multiply-add), as on every BLAS build seen so far."""
    rows = np.random.default_rng(0).normal(size=(512, 3)) * np.random.default_rng(1).uniform(0, 3, (512, 1))
    return all(
        row.dot(row) == (row[0] * row[0] + row[1] * row[1]) + row[2] * row[2]
        and row[:2].dot(row[:2]) == row[0] * row[0] + row[1] * row[1]
        for row in rows
    )


def row_norms(rows: np.ndarray) -> np.ndarray:
    """metaworld's ``np.linalg.norm`` (``sqrt(x.dot(x))``) of each row of an ``(n, 3)`` float64 array.

    :param rows: the vectors, one per row.
    """
    if dot_sums_in_order():
        x, y, z = rows[:, 0], rows[:, 1], rows[:, 2]
        return np.sqrt(x * x + y * y + z * z)
    return np.array([math.sqrt(row.dot(row)) for row in rows])


def norm3(x: float, y: float, z: float) -> float:
    """metaworld's ``np.linalg.norm`` of the 3-vector ``(x, y, z)``, on Python floats.

    :param x: first component.
    :param y: second component.
    :param z: third component.
    """
    if dot_sums_in_order():
        return math.sqrt(x * x + y * y + z * z)
    vector = np.array((x, y, z))
    return math.sqrt(vector.dot(vector))


class CopiesStep:
    """The rest of ``step`` for copies ``envs`` (metaworld envs of one task, their class
    :func:`~sb3_erp.envs.metaworld_fast.fast_class`'s) once their mocaps have moved.

    :param envs: the copies.
    :param reward: the task's batched reward, or ``None`` for each copy's ``evaluate_state``.
    :param objects: the task's batched objects, or ``None`` for each copy's own methods.
    """

    def __init__(self, envs: Sequence[Any], reward: BatchedReward | None = None, objects: ObjectRows | None = None) -> None:
        self.envs = list(envs)
        self.reward = reward
        self.objects = objects
        self._spaces: list[Any] = []
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Observations, rewards and infos of one step.

        :param actions: one action per copy, ``(n, 4)``; the mocaps already moved by their first three.
        """
        envs = self.envs
        for env, grip in zip(envs, actions[:, -1]):
            env._simulate(grip)
            mujoco.mj_forward(env.model, env.data)
        obs = self._observations()
        if self.reward is not None:
            values, infos = self.reward(envs, obs, actions)
            rewards = np.array(values, dtype=np.float64)
        else:
            rewards = np.empty(len(envs))
            infos = []
            for i, (env, row, action) in enumerate(zip(envs, obs, actions)):
                rewards[i], info = env.evaluate_state(row, action)
                infos.append(info)
        return obs, rewards, infos

    def _observations(self) -> np.ndarray:
        # _FastSawyer._get_obs of every copy, clipped to its observation space; each copy keeps
        # its rows as its previous and last stable observation, as its own step would.
        envs = self.envs
        views = [env._fast_views for env in envs]
        size = 4 + envs[0]._obs_obj_max_len
        curr = np.zeros((len(envs), size))
        curr[:, :3] = [v.hand_xpos for v in views]
        between = np.array([v.claw_xpos[0] for v in views]) - np.array([v.claw_xpos[1] for v in views])
        curr[:, 3] = np.clip(row_norms(between) / 0.1, 0.0, 1.0)
        if self.objects is not None:
            self.objects(envs, curr)
        else:
            for env, row in zip(envs, curr):
                place_objects(env, row)
        obs = np.zeros((len(envs), 2 * size + 3))
        obs[:, :size] = curr
        obs[:, size : 2 * size] = [env._prev_obs for env in envs]
        for env, row, own in zip(envs, obs, curr):
            if not env._partially_observable:
                row[2 * size :] = env._get_pos_goal()
            env._prev_obs = own
        low, high = self._observation_bounds()
        clip_ufunc(obs, low, high, out=obs)
        for env, row in zip(envs, obs):
            env._last_stable_obs = row
        return obs

    def _observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        # Every copy's sawyer_observation_space (a cached property, rebuilt after a state
        # restore), compared once per set of space objects, which are held here so that none is
        # freed and its id reused; one row of bounds per copy if they differ.
        spaces = [env.sawyer_observation_space for env in self.envs]
        if self._bounds is None or len(spaces) != len(self._spaces) or any(a is not b for a, b in zip(spaces, self._spaces)):
            low, high = spaces[0].low, spaces[0].high
            if not all(np.array_equal(s.low, low) and np.array_equal(s.high, high) for s in spaces):
                low, high = np.stack([s.low for s in spaces]), np.stack([s.high for s in spaces])
            self._spaces, self._bounds = spaces, (low, high)
        return self._bounds
