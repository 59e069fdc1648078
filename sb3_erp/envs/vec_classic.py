"""gymnasium's ``CartPole-v1`` and ``Acrobot-v1`` as batched VecEnvs.

Each gives, seed for seed and action for action, the observations, rewards, dones and infos of
SB3's ``make_vec_env(env_id, n_envs, seed)`` (``tests/test_vec_classic.py`` checks it): the
env's own arithmetic, in the same order, on one array per state variable instead of one Python
env per copy, each copy drawing from its own generator. The template env is built with
``gym.make(env_id, **env_kwargs)``, so its keyword arguments (``sutton_barto_reward``) and its
registered time limit apply, and its class constants (``dt``, ``book_or_nips``, masses, ...) are read.

gymnasium's own ``CartPoleVectorEnv`` is not used: its copies share one generator, so its
episodes differ from those of the envs every other SB3 user builds.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_erp.envs.vec_batched import BatchedVecEnv, registered_template, squares


class _DiscreteClassicVecEnv(BatchedVecEnv):
    """A :class:`BatchedVecEnv` of a registered classic-control env with ``Discrete`` actions and
    a float64 state of :attr:`state_size` values per copy.

    :param n_envs: copies.
    :param env_kwargs: keyword arguments of ``gym.make(env_id, ...)``.
    :param max_episode_steps: truncation length (default: the registered one).
    """

    env_id: str
    state_size: int = 4

    def __init__(self, n_envs: int, env_kwargs: dict[str, Any] | None = None, max_episode_steps: int | None = None) -> None:
        template, limit = registered_template(self.env_id, env_kwargs, max_episode_steps)
        super().__init__(template, n_envs, limit, env_id=self.env_id)
        assert isinstance(self.action_space, spaces.Discrete)
        self.state = np.zeros((n_envs, self.state_size))

    def _check_actions(self, actions: np.ndarray) -> None:
        n = int(self.action_space.n)  # type: ignore[attr-defined]
        if actions.shape != (self.num_envs,) or actions.dtype.kind not in "iu" or actions.min() < 0 or actions.max() >= n:
            raise ValueError(f"{self.env_id} takes one action in 0..{n - 1} per env ({self.num_envs}), got {actions!r}")

    def _extra_state(self) -> dict[str, Any]:
        return {"env_id": self.env_id, "state": self.state.copy()}

    def _set_extra_state(self, state: dict[str, Any]) -> None:
        if state.get("env_id") != self.env_id or np.shape(state["state"]) != self.state.shape:
            raise ValueError(f"the saved env state is for a different task or number of envs than this {type(self).__name__}")
        self.state[:] = state["state"]


class CartPoleVecEnv(_DiscreteClassicVecEnv):
    """``n_envs`` copies of ``CartPole-v1``; parameters as :class:`_DiscreteClassicVecEnv`'s."""

    env_id = "CartPole-v1"

    def _reset_copy(self, i: int, rng: np.random.Generator) -> None:
        self.state[i] = rng.uniform(low=-0.05, high=0.05, size=(4,))

    def _observations(self) -> np.ndarray:
        return self.state.astype(np.float32)

    def _advance(self, actions: np.ndarray) -> None:
        env = self._template
        x, x_dot, theta, theta_dot = self.state.T
        force = np.where(actions == 1, env.force_mag, -env.force_mag)
        costheta = np.cos(theta)
        sintheta = np.sin(theta)
        temp = (force + env.polemass_length * np.square(theta_dot) * sintheta) / env.total_mass
        thetaacc = (env.gravity * sintheta - costheta * temp) / (
            env.length * (4.0 / 3.0 - env.masspole * np.square(costheta) / env.total_mass)
        )
        xacc = temp - env.polemass_length * thetaacc * costheta / env.total_mass
        if env.kinematics_integrator == "euler":
            x = x + env.tau * x_dot
            x_dot = x_dot + env.tau * xacc
            theta = theta + env.tau * theta_dot
            theta_dot = theta_dot + env.tau * thetaacc
        else:  # semi-implicit euler
            x_dot = x_dot + env.tau * xacc
            x = x + env.tau * x_dot
            theta_dot = theta_dot + env.tau * thetaacc
            theta = theta + env.tau * theta_dot
        self.state = np.stack([x, x_dot, theta, theta_dot], axis=1)

    def _step_results(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        env = self._template
        x, theta = self.state[:, 0], self.state[:, 2]
        terminated = (x < -env.x_threshold) | (x > env.x_threshold) | (theta < -env.theta_threshold_radians)
        terminated |= theta > env.theta_threshold_radians
        if env._sutton_barto_reward:
            rewards = np.where(terminated, -1.0, 0.0)
        else:
            rewards = np.ones(self.num_envs)
        return self._observations(), rewards, terminated, [{} for _ in range(self.num_envs)]


class AcrobotVecEnv(_DiscreteClassicVecEnv):
    """``n_envs`` copies of ``Acrobot-v1`` (its ``rk4`` over ``[0, dt]``, ``wrap``, ``bound``);
    parameters as :class:`_DiscreteClassicVecEnv`'s. ``torque_noise_max`` must be 0 (the default)."""

    env_id = "Acrobot-v1"

    def __init__(self, n_envs: int, env_kwargs: dict[str, Any] | None = None, max_episode_steps: int | None = None) -> None:
        super().__init__(n_envs, env_kwargs, max_episode_steps)
        if self._template.torque_noise_max > 0:
            raise ValueError("AcrobotVecEnv does not draw torque noise: build the gymnasium envs (vectorized=False)")
        # A freshly reset copy holds float32 values, and the env computes that observation in float32.
        self._fresh = np.ones(n_envs, dtype=bool)

    def _reset_copy(self, i: int, rng: np.random.Generator) -> None:
        self.state[i] = rng.uniform(low=-0.1, high=0.1, size=(4,)).astype(np.float32)
        self._fresh[i] = True

    def _observations(self) -> np.ndarray:
        obs = self._observe(self.state)
        if self._fresh.any():
            obs[self._fresh] = self._observe(self.state[self._fresh].astype(np.float32))
        return obs.astype(np.float32)

    @staticmethod
    def _observe(s: np.ndarray) -> np.ndarray:
        return np.stack([np.cos(s[:, 0]), np.sin(s[:, 0]), np.cos(s[:, 1]), np.sin(s[:, 1]), s[:, 2], s[:, 3]], axis=1)

    def _dsdt(self, y: np.ndarray) -> np.ndarray:
        """The env's ``_dsdt`` for every copy: ``y`` holds (theta1, theta2, dtheta1, dtheta2, torque)
        per row. The same operations in the same order; the products and sums of constants that
        the env's expressions start with are folded (exactly: they are evaluated first there too),
        and cos and sin of theta2 computed once."""
        env = self._template
        m1, m2 = env.LINK_MASS_1, env.LINK_MASS_2
        l1, lc1, lc2 = env.LINK_LENGTH_1, env.LINK_COM_POS_1, env.LINK_COM_POS_2
        I1 = I2 = env.LINK_MOI
        g = 9.8
        pi = math.pi
        a, theta1, theta2, dtheta1, dtheta2 = y[:, 4], y[:, 0], y[:, 1], y[:, 2], y[:, 3]
        cos2, sin2 = np.cos(theta2), np.sin(theta2)
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos2) + I1 + I2
        d2 = m2 * (lc2**2 + l1 * lc2 * cos2) + I2
        n = len(y)
        # C pow's squares, as the env's scalar code rounds them, in one call for the three.
        sq = squares(np.concatenate([dtheta2, dtheta1, d2]))
        sq_dtheta2, sq_dtheta1, sq_d2 = sq[:n], sq[n : 2 * n], sq[2 * n :]
        phi2 = m2 * lc2 * g * np.cos(theta1 + theta2 - pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * sq_dtheta2 * sin2
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin2
            + (m1 * lc1 + m2 * l1) * g * np.cos(theta1 - pi / 2)
            + phi2
        )
        if env.book_or_nips == "nips":
            ddtheta2 = (a + d2 / d1 * phi1 - phi2) / (m2 * lc2**2 + I2 - sq_d2 / d1)
        else:
            ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * sq_dtheta1 * sin2 - phi2) / (m2 * lc2**2 + I2 - sq_d2 / d1)
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        out = np.zeros((n, 5))
        out[:, 0], out[:, 1], out[:, 2], out[:, 3] = dtheta1, dtheta2, ddtheta1, ddtheta2
        return out

    def _advance(self, actions: np.ndarray) -> None:
        env = self._template
        torque = np.asarray(env.AVAIL_TORQUE, dtype=np.float64)[actions]
        y0 = np.concatenate([self.state, torque[:, None]], axis=1)
        t = [0, env.dt]
        dt = t[1] - t[0]
        dt2 = dt / 2.0
        k1 = self._dsdt(y0)
        k2 = self._dsdt(y0 + dt2 * k1)
        k3 = self._dsdt(y0 + dt2 * k2)
        k4 = self._dsdt(y0 + dt * k3)
        ns = (y0 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4))[:, :4]
        pi = math.pi
        for j in (0, 1):  # wrap into [-pi, pi], subtracting or adding 2 pi as often as the env does
            column = ns[:, j]
            while (column > pi).any():
                column = np.where(column > pi, column - 2 * pi, column)
            while (column < -pi).any():
                column = np.where(column < -pi, column + 2 * pi, column)
            ns[:, j] = column
        ns[:, 2] = np.minimum(np.maximum(ns[:, 2], -env.MAX_VEL_1), env.MAX_VEL_1)
        ns[:, 3] = np.minimum(np.maximum(ns[:, 3], -env.MAX_VEL_2), env.MAX_VEL_2)
        self.state = ns
        self._fresh[:] = False

    def _step_results(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        s = self.state
        terminated = -np.cos(s[:, 0]) - np.cos(s[:, 1] + s[:, 0]) > 1.0
        rewards = np.where(terminated, 0.0, -1.0)
        return self._observations(), rewards, terminated, [{} for _ in range(self.num_envs)]

    def _extra_state(self) -> dict[str, Any]:
        return {**super()._extra_state(), "fresh": self._fresh.copy()}

    def _set_extra_state(self, state: dict[str, Any]) -> None:
        super()._set_extra_state(state)
        self._fresh[:] = state["fresh"]


#: The classic-control batched VecEnvs, by gymnasium id.
CLASSIC_ENVS: dict[str, type[_DiscreteClassicVecEnv]] = {
    CartPoleVecEnv.env_id: CartPoleVecEnv,
    AcrobotVecEnv.env_id: AcrobotVecEnv,
}
