"""All copies of one Meta-World task in one SB3 VecEnv, with metaworld's results at a few times its speed.

:class:`MetaWorldVecEnv` builds each copy as metaworld builds it (``gym.make("Meta-World/MT1",
env_name=..., seed=...)``: the task's 50 goal variations, its reward version) and keeps the
unwrapped env, whose class it swaps for :func:`~sb3_erp.envs.metaworld_fast.fast_class`'s
(the same step, less Python). What the wrapper stack adds is reproduced once for all copies (a
:class:`~sb3_erp.envs.vec_batched.BatchedVecEnv`): ``RandomTaskSelectWrapper``'s goal draw at
every reset (from the env's own generator), ``TimeLimit``'s truncation, SB3's ``Monitor`` and
``DummyVecEnv``, and :class:`~sb3_erp.envs.metaworld.MetaWorldTask`'s seeding and
``is_success``. The copies step together (:class:`~sb3_erp.envs.metaworld_batched.CopiesStep`:
the physics copy by copy, the observations of all copies as one array, on MT10 the rewards too,
:mod:`~sb3_erp.envs.metaworld_rewards`). Seed for seed and action for action, observations,
rewards, dones and infos are those of :func:`~sb3_erp.envs.metaworld.make_metaworld_tasks` on
metaworld's own envs (the equality tests compare them bit for bit).

Its state (:meth:`get_state`) holds each copy's physics, the model fields metaworld moves at a
reset (goal sites, object bodies) and the env's Python attributes, so a resumed run continues
its episodes exactly.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from sb3_erp.common.multitask.vec_env import clip_ufunc
from sb3_erp.envs.metaworld_batched import CopiesStep
from sb3_erp.envs.metaworld_build import FastUnavailable, shared_benchmarks
from sb3_erp.envs.metaworld_fast import _MOCAP_QUAT, fast_env
from sb3_erp.envs.metaworld_goals import goal_option
from sb3_erp.envs.metaworld_rewards import batched_objects, batched_reward
from sb3_erp.envs.vec_batched import BatchedVecEnv

#: Keyword arguments of ``gym.make("Meta-World/MT1", ...)`` this VecEnv reproduces; any other
#: (rendering, one-hot ids, reward normalisation, ...) needs metaworld's own envs.
SUPPORTED_KWARGS = ("reward_function_version", "max_episode_steps")
#: Model fields metaworld's resets write (goal sites, object bodies, the mocap weld).
_MODEL_FIELDS = ("body_pos", "body_quat", "site_pos", "eq_data")
#: An env's attributes that are not state: MuJoCo objects, the renderer, its registration, views.
_NOT_STATE = ("model", "data", "mujoco_renderer", "spec", "_fast_views")
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def _wrapper(env: gym.Env, name: str) -> gym.Env:
    # Matched by the classes' names, a subclass included: importing rl_zoo3 replaces gymnasium's
    # TimeLimit with its PatchedTimeLimit (the one metaworld then builds), and the stack's classes
    # are metaworld's, which this module does not import.
    while not any(cls.__name__ == name for cls in type(env).__mro__):
        if not hasattr(env, "env"):
            raise FastUnavailable(f"metaworld's env stack has no {name} (metaworld {_version()})")
        env = env.env
    return env


def _version() -> str:
    from importlib.metadata import version

    return version("metaworld")


class MetaWorldVecEnv(BatchedVecEnv):
    """``len(seeds)`` copies of Meta-World task ``name``, copy ``j`` seeded ``seeds[j]``.

    :param name: task name (``"reach-v3"``).
    :param seeds: the copies' seeds (goal choices and draws), as ``make_metaworld_env``'s.
    :param benchmark_seed: seed of the task's 50 goal variations.
    :param kwargs: keyword arguments of ``gym.make("Meta-World/MT1", ...)`` among
        :data:`SUPPORTED_KWARGS`.
    """

    own_attributes = (*BatchedVecEnv.own_attributes, "task_name", "tasks")

    def __init__(self, name: str, seeds: Sequence[int], benchmark_seed: int, **kwargs: Any) -> None:
        unknown = sorted(set(kwargs) - set(SUPPORTED_KWARGS))
        if unknown:
            raise ValueError(f"MetaWorldVecEnv does not reproduce {unknown}: use metaworld's own envs (fast=False)")
        self.task_name = name
        self.envs: list[Any] = []
        stack = None
        for seed in seeds:
            with shared_benchmarks():
                stack = gym.make("Meta-World/MT1", env_name=name, seed=benchmark_seed, disable_env_checker=True, **kwargs)
            env = stack.unwrapped
            try:
                fast_env(env)
            except TypeError as exc:
                raise FastUnavailable(str(exc)) from None
            env.seed(seed)
            self.envs.append(env)
        assert stack is not None, "at least one seed"
        self.tasks = list(_wrapper(stack, "RandomTaskSelectWrapper").tasks)
        limit = _wrapper(stack, "TimeLimit")._max_episode_steps
        own_limit = self.envs[0].max_path_length
        if limit > own_limit:
            raise ValueError(f"max_episode_steps {limit} is over metaworld's own limit of {own_limit} steps")
        super().__init__(self.envs[0], len(self.envs), limit)
        self.spec = stack.spec
        self.np_randoms = [env.np_random for env in self.envs]
        self._obs = np.zeros((self.num_envs, *self.observation_space.shape), dtype=self.observation_space.dtype)
        self._succeeded = [False] * self.num_envs
        self._next_goals: list[int | None] = [None] * self.num_envs
        # Every copy's mocap position, kept here to move all of them in one operation: only
        # set_xyz_action and the resets write it (MuJoCo does not).
        self._mocap = np.zeros((self.num_envs, 3))
        first = self.envs[0]
        self._copies_step = CopiesStep(self.envs, batched_reward(first), batched_objects(first))
        self._batched_mocap = first.model.nmocap == 1 and all(
            env.action_scale == first.action_scale
            and np.array_equal(env.mocap_low, first.mocap_low)
            and np.array_equal(env.mocap_high, first.mocap_high)
            for env in self.envs
        )

    def _seed_copy(self, i: int, seed: int) -> None:
        # MetaWorldTask.reset(seed=...): env.seed, which also seeds the env's spaces.
        self.envs[i].seed(seed)
        self.np_randoms[i] = self.envs[i].np_random

    def _take_options(self, i: int, options: dict[str, Any]) -> None:
        """``set_options({"goal": g})``: the next :meth:`reset` puts the copy at goal variation
        ``g`` (an index into :attr:`tasks`) without drawing one, as ``MetaWorldTask`` does."""
        self._next_goals[i] = goal_option(options, len(self.tasks))

    def _reset_copy(self, i: int, rng: np.random.Generator) -> None:
        env = self.envs[i]
        goal, self._next_goals[i] = self._next_goals[i], None
        if goal is None:
            # RandomTaskSelectWrapper.reset: a goal variation drawn from the env's generator.
            goal = env.np_random.choice(len(self.tasks))
        env.set_task(self.tasks[goal])
        self._obs[i], _ = env.reset()
        self._succeeded[i] = False
        self._mocap[i] = env.data.mocap_pos[0]

    def _check_actions(self, actions: np.ndarray) -> None:
        if actions.shape != (self.num_envs, *self.action_space.shape):
            raise ValueError(f"expected actions of shape {(self.num_envs, *self.action_space.shape)}, got {actions.shape}")

    def _advance(self, actions: np.ndarray) -> None:
        """Nothing apart: each copy's step gives its dynamics and its results together."""

    def _observations(self) -> np.ndarray:
        return self._obs.copy()

    def _step_results(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, succeeded = self._obs, self._succeeded
        rewards = np.empty(self.num_envs)
        infos = []
        last = (self._steps + 1 >= self.max_episode_steps).tolist()
        envs = self.envs
        if self._batched_mocap:
            # set_xyz_action of every copy at once: the same elementwise arithmetic (float32
            # action times scale, float64 mocap plus delta, clipped), written into each copy.
            first = envs[0]
            moved = self._mocap + clip_ufunc(actions[:, :3], -1, 1) * first.action_scale
            clip_ufunc(moved, first.mocap_low, first.mocap_high, out=moved)
            self._mocap = moved
            for i, env in enumerate(envs):
                if not env._set_task_called:
                    raise RuntimeError("You must call env.set_task before using env.step")
                views = env._fast_views
                views.mocap_pos[0] = moved[i]
                views.mocap_quat[0] = _MOCAP_QUAT
        if self._batched_mocap and not any(env._did_see_sim_exception for env in envs):
            obs[:], rewards, infos = self._copies_step(actions)
        else:
            for i, env in enumerate(envs):
                if self._batched_mocap:
                    obs[i], rewards[i], _, _, info = env._step_moved(actions[i], False)
                else:
                    obs[i], rewards[i], _, _, info = env.step(actions[i])
                infos.append(info)
        for i, info in enumerate(infos):
            succeeded[i] = succeeded[i] or info.get("success", 0.0) == 1.0
            if last[i]:
                info["is_success"] = float(succeeded[i])
        return obs.copy(), rewards, np.zeros(self.num_envs, dtype=bool), infos

    # --- state -------------------------------------------------------------------------------

    def _extra_state(self) -> dict[str, Any]:
        copies = []
        for env in self.envs:
            physics = np.empty(mujoco.mj_stateSize(env.model, _STATE))
            mujoco.mj_getState(env.model, env.data, physics, _STATE)
            attributes, views = {}, {}
            for key, value in vars(env).items():
                if key in _NOT_STATE:
                    continue
                view = _data_view(env.data, value)
                if view is not None:
                    views[key] = view  # an attribute that reads the simulation live
                else:
                    attributes[key] = value
            copies.append(
                {
                    "physics": physics,
                    "model": {field: getattr(env.model, field).copy() for field in _MODEL_FIELDS},
                    "attributes": copy.deepcopy(attributes),
                    "views": views,
                }
            )
        return {"copies": copies, "obs": self._obs.copy(), "succeeded": list(self._succeeded)}

    def _set_extra_state(self, state: dict[str, Any]) -> None:
        if "copies" not in state or len(state["copies"]) != self.num_envs:
            raise ValueError("the saved env state is not a MetaWorldVecEnv's of this many copies")
        for i, (env, saved) in enumerate(zip(self.envs, state["copies"])):
            for field, value in saved["model"].items():
                getattr(env.model, field)[:] = value
            attributes = copy.deepcopy(saved["attributes"])
            if "sawyer_observation_space" not in attributes:
                vars(env).pop("sawyer_observation_space", None)
            vars(env).update(attributes)
            for key, (field, offset, shape, strides) in saved["views"].items():
                buffer = getattr(env.data, field)
                setattr(env, key, np.ndarray(shape, np.float64, buffer=buffer, offset=offset, strides=strides))
            mujoco.mj_setState(env.model, env.data, saved["physics"], _STATE)
            mujoco.mj_forward(env.model, env.data)  # positions, contacts, ... for the state
            # mj_forward writes the solver's warm start, part of the state: put it back.
            mujoco.mj_setState(env.model, env.data, saved["physics"], _STATE)
            self._mocap[i] = env.data.mocap_pos[0]
            self.np_randoms[i] = env.np_random
        self._obs[:] = state["obs"]
        self._succeeded = list(state["succeeded"])

    def close(self) -> None:
        for env in self.envs:
            env.close()


#: MjData arrays an env attribute may be a live view of (``data.body(...).xpos`` and the like).
_DATA_FIELDS = (
    *("xpos", "xquat", "xmat", "xipos", "ximat", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat"),
    *("qpos", "qvel", "mocap_pos", "mocap_quat", "subtree_com"),
)


def _data_view(data: mujoco.MjData, value: Any) -> tuple[str, int, tuple[int, ...], tuple[int, ...]] | None:
    """``(field, byte offset, shape, strides)`` if ``value`` is a float64 view into one of ``data``'s arrays."""
    if not isinstance(value, np.ndarray) or value.base is None or value.dtype != np.float64:
        return None
    start = value.__array_interface__["data"][0]
    for field in _DATA_FIELDS:
        array = getattr(data, field)
        base = array.__array_interface__["data"][0]
        if base <= start < base + array.nbytes:
            return field, start - base, value.shape, value.strides
    return None
