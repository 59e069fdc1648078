"""All copies of one gymnasium MuJoCo env stepped in a single SB3 VecEnv, without a wrapper stack.

:class:`MujocoVecEnv` is a :class:`~sb3_erp.envs.vec_batched.BatchedVecEnv` (which reproduces
``TimeLimit``, ``Monitor`` and ``DummyVecEnv``) whose dynamics are MuJoCo's: one ``MjModel`` (the
template env's), one ``MjData`` per copy, stepped in one loop; observations, rewards and
terminations are its subclass's, as batched numpy. Its state (:meth:`get_state`) includes each
copy's physics.

``mj_rnePostConstraint``, which gymnasium calls after every step, is skipped: it only fills
``cacc``, ``cfrc_int`` and ``cfrc_ext``, which neither the next step nor these envs' observations
read (a subclass whose observations need them calls it in :meth:`_step_results`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from sb3_erp.envs.vec_batched import BatchedVecEnv


class MujocoVecEnv(BatchedVecEnv):
    """``n_envs`` copies of the MuJoCo env ``template`` behind ``TimeLimit`` and ``Monitor``.

    Subclasses implement :meth:`_reset_model` (the env's ``reset_model`` draws, in order),
    :meth:`_observations` and :meth:`_step_results`.

    :param template: an unwrapped gymnasium ``MujocoEnv``: its model, constants, spaces and
        renderer serve every copy.
    :param n_envs: copies.
    :param max_episode_steps: truncation length (``TimeLimit``'s).
    :param env_id: as :class:`~sb3_erp.envs.vec_batched.BatchedVecEnv`'s.
    :param observation_space: as :class:`~sb3_erp.envs.vec_batched.BatchedVecEnv`'s.
    :param info_keywords: as :class:`~sb3_erp.envs.vec_batched.BatchedVecEnv`'s.
    """

    #: How to build an env that renders, said in :meth:`get_images`'s error.
    render_hint = 'build the env with env_kwargs={"render_mode": "rgb_array"}'

    def __init__(
        self,
        template: MujocoEnv,
        n_envs: int,
        max_episode_steps: int,
        env_id: str | None = None,
        observation_space: gym.spaces.Box | None = None,
        info_keywords: tuple[str, ...] = (),
    ) -> None:
        self.model = template.model
        self.frame_skip = template.frame_skip
        super().__init__(template, n_envs, max_episode_steps, env_id, observation_space, info_keywords)
        self.datas = [mujoco.MjData(self.model) for _ in range(n_envs)]
        # Each copy's arrays, viewed once: a fresh attribute view of an MjData array costs more
        # than copying the few numbers out of it. MuJoCo never reallocates them.
        self._ctrl = [d.ctrl for d in self.datas]
        self._qpos = [d.qpos for d in self.datas]
        self._qvel = [d.qvel for d in self.datas]
        self.init_qpos = template.init_qpos.copy()
        self.init_qvel = template.init_qvel.copy()

    def _reset_model(self, i: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Copy ``i``'s initial ``qpos`` and ``qvel``, drawn from ``rng`` as the env's ``reset_model`` draws them."""
        raise NotImplementedError

    def _reset_copy(self, i: int, rng: np.random.Generator) -> None:
        data = self.datas[i]
        mujoco.mj_resetData(self.model, data)
        qpos, qvel = self._reset_model(i, rng)
        data.qpos[:] = qpos
        data.qvel[:] = qvel
        mujoco.mj_forward(self.model, data)

    def _check_actions(self, actions: np.ndarray) -> None:
        if actions.shape[1:] != (self.model.nu,):
            # gymnasium's do_simulation check, for the whole batch.
            raise ValueError(f"Action dimension mismatch. Expected {(self.model.nu,)} per env, found {actions.shape[1:]}")

    def _advance(self, actions: np.ndarray) -> None:
        model, nstep, step = self.model, self.frame_skip, mujoco.mj_step
        for data, ctrl, action in zip(self.datas, self._ctrl, actions):
            ctrl[:] = action
            step(model, data, nstep)

    def get_state(self) -> dict[str, Any]:
        """Everything the copies need to continue exactly: physics, random generators, counters."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = []
        for data in self.datas:
            state = np.empty(mujoco.mj_stateSize(self.model, spec))
            mujoco.mj_getState(self.model, data, state, spec)
            physics.append(state)
        return {"physics": physics, **super().get_state()}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`get_state` returned (from an env of the same task and ``n_envs``)."""
        size = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_INTEGRATION)
        physics = state.get("physics")
        if physics is None or len(physics) != self.num_envs or physics[0].shape[0] != size:
            raise ValueError(f"the saved env state is for a different task or number of envs than this {type(self).__name__}")
        for data, physics in zip(self.datas, state["physics"]):
            mujoco.mj_setState(self.model, data, physics, mujoco.mjtState.mjSTATE_INTEGRATION)
            mujoco.mj_forward(self.model, data)
        super().set_state(state)

    def get_images(self) -> list[np.ndarray | None]:
        """Each copy's ``rgb_array`` frame, drawn by the template env's renderer from that copy's state."""
        if self._template.render_mode != "rgb_array":
            raise ValueError(f"this {type(self).__name__} was made without a render mode: {self.render_hint} to render frames")
        frames = []
        template = self._template
        for data in self.datas:
            template.data.qpos[:] = data.qpos
            template.data.qvel[:] = data.qvel
            mujoco.mj_forward(self.model, template.data)
            frames.append(template.render())
        return frames

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError(f"{type(self).__name__} copies share one model: cannot set {attr_name!r} per env")
