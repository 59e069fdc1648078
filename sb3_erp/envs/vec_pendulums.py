"""gymnasium's ``InvertedPendulum-v5`` and ``InvertedDoublePendulum-v5`` as batched VecEnvs.

Each gives, seed for seed and action for action, the observations, rewards, dones and infos of
SB3's ``make_vec_env(env_id, n_envs, seed)`` (``tests/test_vec_pendulums.py`` checks it), with the
env's reset noise, termination and reward computed for all copies at once. The template env is
built with ``gym.make(env_id, **env_kwargs)``, so its keyword arguments (``reset_noise_scale``,
``healthy_reward``, ``frame_skip``, ``xml_file``) and its registered time limit apply.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_erp.envs.vec_batched import registered_template, squares
from sb3_erp.envs.vec_mujoco import MujocoVecEnv


class _RegisteredMujocoVecEnv(MujocoVecEnv):
    """A :class:`MujocoVecEnv` of the registered gymnasium env :attr:`env_id`, its template made
    by ``gym.make`` (so its keyword arguments and registered time limit apply).

    :param n_envs: copies.
    :param env_kwargs: keyword arguments of ``gym.make(env_id, ...)``.
    :param max_episode_steps: truncation length (default: the registered one).
    """

    env_id: str

    def __init__(self, n_envs: int, env_kwargs: dict[str, Any] | None = None, max_episode_steps: int | None = None) -> None:
        template, limit = registered_template(self.env_id, env_kwargs, max_episode_steps)
        super().__init__(template, n_envs, limit, env_id=self.env_id)
        self._noise = template._reset_noise_scale


class InvertedPendulumVecEnv(_RegisteredMujocoVecEnv):
    """``n_envs`` copies of ``InvertedPendulum-v5`` (4 observations, 1 action, +1 per upright step);
    parameters as :class:`_RegisteredMujocoVecEnv`'s."""

    env_id = "InvertedPendulum-v5"

    def _reset_model(self, i: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        model, noise = self.model, self._noise
        qpos = self.init_qpos + rng.uniform(size=model.nq, low=-noise, high=noise)
        qvel = self.init_qvel + rng.uniform(size=model.nv, low=-noise, high=noise)
        return qpos, qvel

    def _observations(self) -> np.ndarray:
        return np.concatenate([np.array(self._qpos), np.array(self._qvel)], axis=1)

    def _step_results(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs = self._observations()
        terminated = ~np.isfinite(obs).all(axis=1) | (np.abs(obs[:, 1]) > 0.2)
        alive = (~terminated).astype(np.int64)
        infos = [{"reward_survive": r} for r in alive.tolist()]
        return obs, alive.astype(np.float64), terminated, infos


class InvertedDoublePendulumVecEnv(_RegisteredMujocoVecEnv):
    """``n_envs`` copies of ``InvertedDoublePendulum-v5`` (9 observations, 1 action); parameters
    as :class:`_RegisteredMujocoVecEnv`'s."""

    env_id = "InvertedDoublePendulum-v5"

    def __init__(self, n_envs: int, env_kwargs: dict[str, Any] | None = None, max_episode_steps: int | None = None) -> None:
        super().__init__(n_envs, env_kwargs, max_episode_steps)
        self._healthy_reward = self._template._healthy_reward
        self._site_xpos = [d.site_xpos for d in self.datas]
        self._qfrc_constraint = [d.qfrc_constraint for d in self.datas]

    def _reset_model(self, i: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        model, noise = self.model, self._noise
        qpos = self.init_qpos + rng.uniform(low=-noise, high=noise, size=model.nq)
        qvel = self.init_qvel + rng.standard_normal(model.nv) * noise
        return qpos, qvel

    def _observations(self, qvel: np.ndarray | None = None) -> np.ndarray:
        qpos = np.array(self._qpos)
        if qvel is None:
            qvel = np.array(self._qvel)
        return np.concatenate(
            [
                qpos[:, :1],
                np.sin(qpos[:, 1:]),
                np.cos(qpos[:, 1:]),
                np.clip(qvel, -10, 10),
                np.clip(np.array(self._qfrc_constraint)[:, :1], -10, 10),
            ],
            axis=1,
        )

    def _step_results(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        qvel = np.array(self._qvel)
        obs = self._observations(qvel)
        site = np.array(self._site_xpos)[:, 0]
        x, y = site[:, 0], site[:, 2]
        terminated = y <= 1
        v1, v2 = qvel[:, 1], qvel[:, 2]
        dist_penalty = 0.01 * squares(x) + squares(y - 2)
        vel_penalty = 1e-3 * squares(v1) + 5e-3 * squares(v2)
        alive_bonus = self._healthy_reward * (~terminated).astype(np.int64)
        rewards = alive_bonus - dist_penalty - vel_penalty
        infos = [
            {"reward_survive": a, "distance_penalty": -d, "velocity_penalty": -v}
            for a, d, v in zip(alive_bonus.tolist(), dist_penalty.tolist(), vel_penalty.tolist())
        ]
        return obs, rewards, terminated, infos


#: The pendulums' batched VecEnvs, by gymnasium id.
PENDULUM_ENVS: dict[str, type[MujocoVecEnv]] = {
    InvertedPendulumVecEnv.env_id: InvertedPendulumVecEnv,
    InvertedDoublePendulumVecEnv.env_id: InvertedDoublePendulumVecEnv,
}
