"""All copies of one reacher stepped in a single SB3 VecEnv, without a gymnasium wrapper stack.

``ReacherVecEnv(n_links, n_envs)`` gives, seed for seed and action for action, the same
observations, rewards, dones and infos as ``make_reacher_tasks(..., vectorized=False)`` (a
``DummyVecEnv`` of ``NLinkReacherEnv`` wrapped in ``TimeLimit``, ``Monitor`` and
``PadObservation``); ``tests/test_vec_reacher.py`` checks it. It shares one ``MjModel`` between
copies, steps their ``MjData`` in one loop and computes observations and rewards as batched
numpy. Monitor's episode info (``r``, ``l``, ``t`` and the ``distance`` and ``path_deviation``
keywords) is reproduced, so VecNormalize, SB3's episode buffers and callbacks work unchanged.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.spaces import Box
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_erp.envs.reacher import NLinkReacherEnv, sample_goal
from sb3_erp.envs.wrappers import padding_index


def _row_norms(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm`` of each row, rounded as the 1-D norm the gymnasium env computes.

    The 1-D norm is ``sqrt(x.dot(x))``; a stacked ``matmul`` of each row with itself makes the same
    dot product (``np.linalg.norm(v, axis=1)`` and ``einsum`` sum in another order and round
    differently in the last bit, which the equality tests with the gymnasium env would catch).
    """
    return np.sqrt(np.matmul(v[:, None, :], v[:, :, None])[:, 0, 0])


class ReacherVecEnv(VecEnv):
    """``n_envs`` copies of an ``n_links`` reacher with padded observations and 50-step episodes.

    :param n_links: links of the arm.
    :param n_envs: copies.
    :param target_layout: layout the observations are padded onto (see ``PadObservation``).
    :param max_episode_steps: truncation length.
    :param env_id: gymnasium id reported as the copies' ``spec`` (task names in the logs).
    :param env_kwargs: keyword arguments of :class:`NLinkReacherEnv` (its model and reward weights).
    """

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
        self._template = NLinkReacherEnv(n_links=n_links, **(env_kwargs or {}))
        self.model = self._template.model
        self.frame_skip = self._template.frame_skip
        self._dist_weight = self._template._reward_dist_weight
        self._ctrl_weight = self._template._reward_control_weight
        self.n_links = n_links
        self._index = padding_index(self._template.observation_layout, target_layout)
        # Where each part of the raw observation (one per layout segment, in order) lands in the
        # padded one, as slices when every part is a contiguous run (always, for the reacher
        # layouts): slice copies are cheaper than a gather.
        self._blocks: list[slice] | None = []
        start = 0
        for width in self._template.observation_layout.values():
            dest = self._index[start : start + width]
            if not np.array_equal(dest, np.arange(dest[0], dest[0] + width)):
                self._blocks = None
                break
            self._blocks.append(slice(int(dest[0]), int(dest[0]) + width))
            start += width
        width = sum(target_layout.values())
        observation_space = Box(-np.inf, np.inf, (width,), dtype=np.float64)
        super().__init__(n_envs, observation_space, self._template.action_space)
        self.max_episode_steps = max_episode_steps
        self.spec = gym.spec(env_id) if env_id is not None else None
        self.datas = [mujoco.MjData(self.model) for _ in range(n_envs)]
        # Each copy's arrays, viewed once: a fresh attribute view of an MjData array costs more
        # than copying the few numbers out of it. MuJoCo never reallocates them.
        self._ctrl = [d.ctrl for d in self.datas]
        self._qpos = [d.qpos for d in self.datas]
        self._qvel = [d.qvel for d in self.datas]
        self._xpos = [d.xpos for d in self.datas]
        self._fingertip = self.model.body("fingertip").id
        self._target = self.model.body("target").id
        self.init_qpos = self._template.init_qpos.copy()
        self.init_qvel = self._template.init_qvel.copy()
        self.np_randoms: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n_envs)]
        self._steps = np.zeros(n_envs, dtype=np.int64)
        self._returns = [0.0] * n_envs
        self._path_length = np.zeros(n_envs)
        self._straight_line = np.zeros(n_envs)
        self._previous_fingertip = np.zeros((n_envs, 2))
        self._t_start = time.time()
        self._actions: np.ndarray | None = None

    # --- physics ---------------------------------------------------------------------------

    def _reset_env(self, i: int, seed: int | None) -> None:
        if seed is not None:
            self.np_randoms[i], _ = seeding.np_random(seed)
        rng, data = self.np_randoms[i], self.datas[i]
        mujoco.mj_resetData(self.model, data)
        # The draws of NLinkReacherEnv.reset_model, in the same order.
        qpos = rng.uniform(low=-0.1, high=0.1, size=self.model.nq) + self.init_qpos
        fixed = self._template.fixed_goal
        qpos[-2:] = sample_goal(rng) if fixed is None else fixed
        qvel = self.init_qvel + rng.uniform(low=-0.005, high=0.005, size=self.model.nv)
        qvel[-2:] = 0
        data.qpos[:] = qpos
        data.qvel[:] = qvel
        mujoco.mj_forward(self.model, data)
        self._steps[i] = 0
        self._returns[i] = 0.0
        fingertip = data.xpos[self._fingertip, :2].copy()
        self._previous_fingertip[i] = fingertip
        self._path_length[i] = 0.0
        self._straight_line[i] = np.linalg.norm(data.xpos[self._target, :2] - fingertip)

    def _observations(self, xpos: np.ndarray | None = None) -> np.ndarray:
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

    # --- VecEnv API ------------------------------------------------------------------------

    def reset(self) -> VecEnvObs:
        for i in range(self.num_envs):
            self._reset_env(i, self._seeds[i])
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [
            {"fingertip": d.xpos[self._fingertip, :2].copy(), "target": d.xpos[self._target, :2].copy()} for d in self.datas
        ]
        return self._observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        actions = self._actions
        assert actions is not None, "step_async must come first"
        model, nstep, step = self.model, self.frame_skip, mujoco.mj_step
        for data, ctrl, action in zip(self.datas, self._ctrl, actions):
            ctrl[:] = action
            step(model, data, nstep)
        xpos = np.array(self._xpos)
        obs = self._observations(xpos)
        fingertip, target = xpos[:, self._fingertip, :2], xpos[:, self._target, :2]
        distance = _row_norms(xpos[:, self._fingertip] - xpos[:, self._target])
        reward_dist = -distance * self._dist_weight
        reward_ctrl = -np.add.reduce(np.square(actions), axis=1) * self._ctrl_weight
        rewards = reward_dist + reward_ctrl
        self._path_length += _row_norms(fingertip - self._previous_fingertip)
        self._previous_fingertip = fingertip.copy()  # reset rows are written into it
        deviation = self._path_length - self._straight_line
        self._steps += 1
        dones = self._steps >= self.max_episode_steps
        infos: list[dict[str, Any]] = []
        returns = self._returns
        reward_list, dist_list, ctrl_list = rewards.tolist(), reward_dist.tolist(), reward_ctrl.tolist()
        done_list = dones.tolist()
        for i, done in enumerate(done_list):
            # Monitor sums the float rewards in order: so does this.
            returns[i] += reward_list[i]
            # fingertip and target rows are views of this step's fresh xpos array.
            info = {
                "reward_dist": dist_list[i],
                "reward_ctrl": ctrl_list[i],
                "fingertip": fingertip[i],
                "target": target[i],
                "distance": distance[i],
                "path_deviation": deviation[i],
                "TimeLimit.truncated": done,
            }
            if done:
                info["episode"] = {
                    "r": round(returns[i], 6),
                    "l": int(self._steps[i]),
                    "t": round(time.time() - self._t_start, 6),
                    "distance": distance[i],
                    "path_deviation": deviation[i],
                }
                info["terminal_observation"] = obs[i].copy()
                self._reset_env(i, None)
            infos.append(info)
        if True in done_list:
            fresh = self._observations()
            obs[dones] = fresh[dones]
        return obs, rewards.astype(np.float32), dones, infos

    def get_state(self) -> dict[str, Any]:
        """Everything the copies need to continue exactly: physics, random generators, counters."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = []
        for data in self.datas:
            state = np.empty(mujoco.mj_stateSize(self.model, spec))
            mujoco.mj_getState(self.model, data, state, spec)
            physics.append(state)
        return {
            "physics": physics,
            "rng": [g.bit_generator.state for g in self.np_randoms],
            "steps": self._steps.copy(),
            "returns": list(self._returns),
            "path_length": self._path_length.copy(),
            "straight_line": self._straight_line.copy(),
            "previous_fingertip": self._previous_fingertip.copy(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`get_state` returned (from an env with the same arm and ``n_envs``)."""
        if len(state["physics"]) != self.num_envs or state["physics"][0].shape[0] != mujoco.mj_stateSize(
            self.model, mujoco.mjtState.mjSTATE_INTEGRATION
        ):
            raise ValueError("the saved env state is for a different arm or number of envs")
        for data, physics, rng_state, rng in zip(self.datas, state["physics"], state["rng"], self.np_randoms):
            mujoco.mj_setState(self.model, data, physics, mujoco.mjtState.mjSTATE_INTEGRATION)
            mujoco.mj_forward(self.model, data)
            rng.bit_generator.state = rng_state
        self._steps[:] = state["steps"]
        self._returns = list(state["returns"])
        self._path_length[:] = state["path_length"]
        self._straight_line[:] = state["straight_line"]
        self._previous_fingertip[:] = state["previous_fingertip"]

    def close(self) -> None:
        self._template.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self, attr_name) if attr_name in ("spec", "n_links") else getattr(self._template, attr_name)
        return [value for _ in self._get_indices(indices)]

    def get_images(self) -> list[np.ndarray | None]:
        """Each copy's ``rgb_array`` frame, drawn by the template env's renderer from that copy's
        state (the goal is the red sphere). Needs ``env_kwargs={"render_mode": "rgb_array"}``."""
        if self._template.render_mode != "rgb_array":
            raise ValueError(
                "this ReacherVecEnv was made without a render mode: make it with "
                'make_reacher_tasks(..., env_kwargs={"render_mode": "rgb_array"}) to render frames'
            )
        frames = []
        template = self._template
        for data in self.datas:
            template.data.qpos[:] = data.qpos
            template.data.qvel[:] = data.qvel
            mujoco.mj_forward(self.model, template.data)
            frames.append(template.render())
        return frames

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"ReacherVecEnv copies share one model: cannot set {attr_name!r} per env")

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        raise AttributeError(f"ReacherVecEnv has no per-env {method_name!r}; use the gymnasium env (vectorized=False)")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        # It behaves as a Monitor-wrapped env: it reports SB3's episode info itself.
        from stable_baselines3.common.monitor import Monitor

        return [wrapper_class is Monitor for _ in self._get_indices(indices)]
