"""All copies of one reacher stepped in a single SB3 VecEnv, without a gymnasium wrapper stack.

``ReacherVecEnv(n_links, n_envs)`` gives, seed for seed and action for action, the same
observations, rewards, dones and infos as ``make_reacher_tasks(..., vectorized=False)`` (a
``DummyVecEnv`` of ``NLinkReacherEnv`` wrapped in ``TimeLimit``, ``Monitor`` and
``PadObservation``); ``tests/test_vec_reacher.py`` checks it. It is a
:class:`~sb3_erp.envs.vec_mujoco.MujocoVecEnv` (one ``MjModel``, the copies' ``MjData`` stepped
in one loop) computing observations and rewards as batched numpy. Monitor's episode info (``r``,
``l``, ``t`` and the ``distance`` and ``path_deviation`` keywords) is reproduced, so VecNormalize,
SB3's episode buffers and callbacks work unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium.spaces import Box
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs

from sb3_erp.envs.reacher import NLinkReacherEnv, sample_goal
from sb3_erp.envs.vec_mujoco import MujocoVecEnv
from sb3_erp.envs.wrappers import padding_index


def _row_norms(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm`` of each row, rounded as the 1-D norm the gymnasium env computes.

    The 1-D norm is ``sqrt(x.dot(x))``; a stacked ``matmul`` of each row with itself makes the same
    dot product (``np.linalg.norm(v, axis=1)`` and ``einsum`` sum in another order and round
    differently in the last bit, which the equality tests with the gymnasium env would catch).
    """
    return np.sqrt(np.matmul(v[:, None, :], v[:, :, None])[:, 0, 0])


class ReacherVecEnv(MujocoVecEnv):
    """``n_envs`` copies of an ``n_links`` reacher with padded observations and 50-step episodes.

    :param n_links: links of the arm.
    :param n_envs: copies.
    :param target_layout: layout the observations are padded onto (see ``PadObservation``).
    :param max_episode_steps: truncation length.
    :param env_id: gymnasium id reported as the copies' ``spec`` (task names in the logs).
    :param env_kwargs: keyword arguments of :class:`NLinkReacherEnv` (its model and reward weights).
    """

    own_attributes = ("spec", "info_keywords", "n_links")
    render_hint = 'make it with make_reacher_tasks(..., env_kwargs={"render_mode": "rgb_array"})'

    def __init__(
        self,
        n_links: int,
        n_envs: int,
        target_layout: Mapping[str, int],
        max_episode_steps: int = 50,
        env_id: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        # One ordinary env provides the model, spaces and constants, so the two can never drift apart.
        template = NLinkReacherEnv(n_links=n_links, **(env_kwargs or {}))
        self._dist_weight = template._reward_dist_weight
        self._ctrl_weight = template._reward_control_weight
        self.n_links = n_links
        self._index = padding_index(template.observation_layout, target_layout)
        # Where each part of the raw observation (one per layout segment, in order) lands in the
        # padded one, as slices when every part is a contiguous run (always, for the reacher
        # layouts): slice copies are cheaper than a gather.
        self._blocks: list[slice] | None = []
        start = 0
        for width in template.observation_layout.values():
            dest = self._index[start : start + width]
            if not np.array_equal(dest, np.arange(dest[0], dest[0] + width)):
                self._blocks = None
                break
            self._blocks.append(slice(int(dest[0]), int(dest[0]) + width))
            start += width
        width = sum(target_layout.values())
        super().__init__(
            template,
            n_envs,
            max_episode_steps,
            env_id=env_id,
            observation_space=Box(-np.inf, np.inf, (width,), dtype=np.float64),
            info_keywords=("distance", "path_deviation"),
        )
        self._xpos = [d.xpos for d in self.datas]
        self._fingertip = self.model.body("fingertip").id
        self._target = self.model.body("target").id
        self._path_length = np.zeros(n_envs)
        self._straight_line = np.zeros(n_envs)
        self._previous_fingertip = np.zeros((n_envs, 2))

    def _reset_model(self, i: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        # The draws of NLinkReacherEnv.reset_model, in the same order.
        qpos = rng.uniform(low=-0.1, high=0.1, size=self.model.nq) + self.init_qpos
        fixed = self._template.fixed_goal
        qpos[-2:] = sample_goal(rng) if fixed is None else fixed
        qvel = self.init_qvel + rng.uniform(low=-0.005, high=0.005, size=self.model.nv)
        qvel[-2:] = 0
        return qpos, qvel

    def _after_reset(self, i: int) -> None:
        data = self.datas[i]
        fingertip = data.xpos[self._fingertip, :2].copy()
        self._previous_fingertip[i] = fingertip
        self._path_length[i] = 0.0
        self._straight_line[i] = np.linalg.norm(data.xpos[self._target, :2] - fingertip)

    def _reset_info(self, i: int) -> dict[str, Any]:
        xpos = self.datas[i].xpos
        return {"fingertip": xpos[self._fingertip, :2].copy(), "target": xpos[self._target, :2].copy()}

    def _observations(self, xpos: np.ndarray | None = None) -> VecEnvObs:
        n = self.n_links
        # np.array of the copies' views costs half of np.stack's for these small arrays.
        qpos = np.array(self._qpos)
        qvel = np.array(self._qvel)
        if xpos is None:
            xpos = np.array(self._xpos)
        parts = [
            np.cos(qpos[:, :n]),
            np.sin(qpos[:, :n]),
            qpos[:, n:],
            qvel[:, :n],
            (xpos[:, self._fingertip] - xpos[:, self._target])[:, :2],
        ]
        obs = np.zeros((self.num_envs, self.observation_space.shape[0]))
        if self._blocks is not None:
            for part, dest in zip(parts, self._blocks):
                obs[:, dest] = part
        else:
            obs[:, self._index] = np.concatenate(parts, axis=1)
        return obs

    def _step_results(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        xpos = np.array(self._xpos)
        obs = self._observations(xpos)
        fingertip, target = xpos[:, self._fingertip, :2], xpos[:, self._target, :2]
        distance = _row_norms(xpos[:, self._fingertip] - xpos[:, self._target])
        reward_dist = -distance * self._dist_weight
        reward_ctrl = -np.add.reduce(np.square(actions), axis=1) * self._ctrl_weight
        self._path_length += _row_norms(fingertip - self._previous_fingertip)
        self._previous_fingertip = fingertip.copy()  # reset rows are written into it
        deviation = self._path_length - self._straight_line
        dist_list, ctrl_list = reward_dist.tolist(), reward_ctrl.tolist()
        # fingertip and target rows are views of this step's fresh xpos array.
        infos = [
            {
                "reward_dist": dist_list[i],
                "reward_ctrl": ctrl_list[i],
                "fingertip": fingertip[i],
                "target": target[i],
                "distance": distance[i],
                "path_deviation": deviation[i],
            }
            for i in range(self.num_envs)
        ]
        return obs, reward_dist + reward_ctrl, np.zeros(self.num_envs, dtype=bool), infos

    def _extra_state(self) -> dict[str, Any]:
        return {
            "path_length": self._path_length.copy(),
            "straight_line": self._straight_line.copy(),
            "previous_fingertip": self._previous_fingertip.copy(),
        }

    def _set_extra_state(self, state: dict[str, Any]) -> None:
        self._path_length[:] = state["path_length"]
        self._straight_line[:] = state["straight_line"]
        self._previous_fingertip[:] = state["previous_fingertip"]
