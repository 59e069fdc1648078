"""All copies of one gymnasium MuJoCo env stepped in a single SB3 VecEnv, without a wrapper stack.

SB3's ``make_vec_env`` builds ``n_envs`` gymnasium envs, each behind ``PassiveEnvChecker``,
``OrderEnforcing``, ``TimeLimit`` and ``Monitor``, and steps them one by one in a ``DummyVecEnv``:
for the small MuJoCo tasks (pendulums, reachers) those Python layers and the per-copy observation
and reward code cost more than the physics. :class:`MujocoVecEnv` keeps one ``MjModel`` (the
template env's), one ``MjData`` per copy, steps them in one loop and leaves observations, rewards
and terminations to its subclass as batched numpy, while it reproduces what the wrapper stack
adds: seeding at reset (``VecEnv.seed``), ``TimeLimit``'s truncation, ``Monitor``'s episode info
(``r``, ``l``, ``t`` and info keywords), ``DummyVecEnv``'s ``TimeLimit.truncated``,
``terminal_observation`` and auto-reset. A subclass gives, seed for seed and action for action,
the gymnasium stack's observations, rewards, dones and infos (tests check each against it).

It also saves and restores its whole state (:meth:`get_state`, :meth:`set_state`), so a resumed
run continues its episodes exactly where the checkpoint left them.

``mj_rnePostConstraint``, which gymnasium calls after every step, is skipped: it only fills
``cacc``, ``cfrc_int`` and ``cfrc_ext``, which neither the next step nor these envs' observations
read (a subclass whose observations need them calls it in :meth:`_step_results`).
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn


class MujocoVecEnv(VecEnv):
    """``n_envs`` copies of the MuJoCo env ``template`` behind ``TimeLimit`` and ``Monitor``.

    Subclasses implement :meth:`_reset_model` (the env's ``reset_model`` draws, in order),
    :meth:`_observations` and :meth:`_step_results`.

    :param template: an unwrapped gymnasium ``MujocoEnv``: its model, constants, spaces and
        renderer serve every copy.
    :param n_envs: copies.
    :param max_episode_steps: truncation length (``TimeLimit``'s).
    :param env_id: gymnasium id reported as the copies' ``spec`` (task names in the logs).
    :param observation_space: the copies' observation space (default: the template's).
    :param info_keywords: step-info keys copied into each episode's info at its end, as
        ``Monitor(info_keywords=...)`` does.
    """

    #: Attributes :meth:`get_attr` reads from this VecEnv rather than from the template env.
    own_attributes: tuple[str, ...] = ("spec",)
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
        self._template = template
        self.model = template.model
        self.frame_skip = template.frame_skip
        super().__init__(n_envs, observation_space or template.observation_space, template.action_space)
        self.max_episode_steps = max_episode_steps
        self.info_keywords = info_keywords
        self.spec = gym.spec(env_id) if env_id is not None else None
        self.datas = [mujoco.MjData(self.model) for _ in range(n_envs)]
        # Each copy's arrays, viewed once: a fresh attribute view of an MjData array costs more
        # than copying the few numbers out of it. MuJoCo never reallocates them.
        self._ctrl = [d.ctrl for d in self.datas]
        self._qpos = [d.qpos for d in self.datas]
        self._qvel = [d.qvel for d in self.datas]
        self.init_qpos = template.init_qpos.copy()
        self.init_qvel = template.init_qvel.copy()
        self.np_randoms: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n_envs)]
        self._steps = np.zeros(n_envs, dtype=np.int64)
        self._returns = [0.0] * n_envs
        self._t_start = time.time()
        self._actions: np.ndarray | None = None

    # --- what a subclass defines -------------------------------------------------------------

    def _reset_model(self, i: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Copy ``i``'s initial ``qpos`` and ``qvel``, drawn from ``rng`` as the env's ``reset_model`` draws them."""
        raise NotImplementedError

    def _observations(self) -> np.ndarray:
        """Every copy's current observation, one row each."""
        raise NotImplementedError

    def _step_results(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """After the physics step of ``actions``: observations, float64 rewards, terminations and
        the env's own step infos, one per copy (before the time limit and auto-reset)."""
        raise NotImplementedError

    def _after_reset(self, i: int) -> None:
        """Hook: copy ``i`` was just reset (episode bookkeeping of a subclass)."""

    def _reset_info(self, i: int) -> dict[str, Any]:
        """The info the env's ``reset`` returns for copy ``i``."""
        return {}

    def _extra_state(self) -> dict[str, Any]:
        """A subclass's own episode state, for :meth:`get_state`."""
        return {}

    def _set_extra_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`_extra_state` returned."""

    # --- physics -----------------------------------------------------------------------------

    def _reset_env(self, i: int, seed: int | None) -> None:
        if seed is not None:
            self.np_randoms[i], _ = seeding.np_random(seed)
        data = self.datas[i]
        mujoco.mj_resetData(self.model, data)
        qpos, qvel = self._reset_model(i, self.np_randoms[i])
        data.qpos[:] = qpos
        data.qvel[:] = qvel
        mujoco.mj_forward(self.model, data)
        self._steps[i] = 0
        self._returns[i] = 0.0
        self._after_reset(i)

    # --- VecEnv API --------------------------------------------------------------------------

    def reset(self) -> VecEnvObs:
        for i in range(self.num_envs):
            self._reset_env(i, self._seeds[i])
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [self._reset_info(i) for i in range(self.num_envs)]
        return self._observations()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if actions.shape[1:] != (self.model.nu,):
            # gymnasium's do_simulation check, for the whole batch.
            raise ValueError(f"Action dimension mismatch. Expected {(self.model.nu,)} per env, found {actions.shape[1:]}")
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        actions = self._actions
        assert actions is not None, "step_async must come first"
        model, nstep, step = self.model, self.frame_skip, mujoco.mj_step
        for data, ctrl, action in zip(self.datas, self._ctrl, actions):
            ctrl[:] = action
            step(model, data, nstep)
        obs, rewards, terminated, infos = self._step_results(actions)
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        dones = terminated | truncated
        returns = self._returns
        reward_list, done_list = rewards.tolist(), dones.tolist()
        limit_list = (truncated & ~terminated).tolist()
        for i, done in enumerate(done_list):
            # Monitor sums the float rewards in order: so does this.
            returns[i] += reward_list[i]
            info = infos[i]
            info["TimeLimit.truncated"] = limit_list[i]
            if done:
                episode = {"r": round(returns[i], 6), "l": int(self._steps[i]), "t": round(time.time() - self._t_start, 6)}
                for key in self.info_keywords:
                    episode[key] = info[key]
                info["episode"] = episode
                info["terminal_observation"] = obs[i].copy()
                self._reset_env(i, None)
                self.reset_infos[i] = self._reset_info(i)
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
            **self._extra_state(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`get_state` returned (from an env of the same task and ``n_envs``)."""
        if len(state["physics"]) != self.num_envs or state["physics"][0].shape[0] != mujoco.mj_stateSize(
            self.model, mujoco.mjtState.mjSTATE_INTEGRATION
        ):
            raise ValueError(f"the saved env state is for a different task or number of envs than this {type(self).__name__}")
        for data, physics, rng_state, rng in zip(self.datas, state["physics"], state["rng"], self.np_randoms):
            mujoco.mj_setState(self.model, data, physics, mujoco.mjtState.mjSTATE_INTEGRATION)
            mujoco.mj_forward(self.model, data)
            rng.bit_generator.state = rng_state
        self._steps[:] = state["steps"]
        self._returns = list(state["returns"])
        self._set_extra_state(state)

    def close(self) -> None:
        self._template.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self, attr_name) if attr_name in self.own_attributes else getattr(self._template, attr_name)
        return [value for _ in self._get_indices(indices)]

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

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"{type(self).__name__} copies share one model: cannot set {attr_name!r} per env")

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        raise AttributeError(
            f"{type(self).__name__} has no per-env {method_name!r}; build the gymnasium envs instead (vectorized=False)"
        )

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        # It behaves as a Monitor-wrapped env: it reports SB3's episode info itself.
        from stable_baselines3.common.monitor import Monitor

        return [wrapper_class is Monitor for _ in self._get_indices(indices)]
