"""All copies of one gymnasium env stepped in a single SB3 VecEnv, without a wrapper stack.

SB3's ``make_vec_env`` builds ``n_envs`` gymnasium envs, each behind ``PassiveEnvChecker``,
``OrderEnforcing``, ``TimeLimit`` and ``Monitor``, and steps them one by one in a ``DummyVecEnv``:
for small tasks (pendulums, reachers, CartPole, Acrobot) those Python layers and the per-copy
observation and reward code cost more than the dynamics. :class:`BatchedVecEnv` leaves the
dynamics, observations, rewards and terminations to its subclass as batched numpy, and
reproduces what the wrapper stack adds: seeding at reset (``VecEnv.seed``, one generator per
copy, as each gymnasium env has its own), ``TimeLimit``'s truncation, ``Monitor``'s episode info
(``r``, ``l``, ``t`` and info keywords), ``DummyVecEnv``'s ``TimeLimit.truncated``,
``terminal_observation`` and auto-reset. A subclass gives, seed for seed and action for action,
the gymnasium stack's observations, rewards, dones and infos (tests check each against it).

It also saves and restores its whole state (:meth:`get_state`, :meth:`set_state`), so a resumed
run continues its episodes exactly where the checkpoint left them.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn


def squares(values: np.ndarray) -> np.ndarray:
    """``v ** 2`` of each element as an env's scalar code rounds it: a numpy float64 scalar's
    power calls C's ``pow``, which differs from the array power's ``v * v`` in the last bit for
    about one value in a thousand (the equality tests with gymnasium's envs would catch it)."""
    return np.array(list(map(math.pow, values.tolist(), itertools.repeat(2.0, len(values)))))


def registered_template(
    env_id: str, env_kwargs: dict[str, Any] | None = None, max_episode_steps: int | None = None
) -> tuple[gym.Env, int]:
    """The unwrapped env ``gym.make(env_id, **env_kwargs)`` builds (so its keyword arguments
    apply) and its time limit (``max_episode_steps``, else the registered one).

    :param env_id: a registered gymnasium id.
    :param env_kwargs: keyword arguments of ``gym.make``.
    :param max_episode_steps: truncation length (default: the registered one).
    """
    env = gym.make(env_id, **(env_kwargs or {}))
    limit = max_episode_steps or (env.spec.max_episode_steps if env.spec is not None else None)
    if limit is None:
        raise ValueError(f"{env_id} has no registered time limit: pass one as max_episode_steps")
    return env.unwrapped, limit


class BatchedVecEnv(VecEnv):
    """``n_envs`` copies of the env ``template`` behind ``TimeLimit`` and ``Monitor``.

    It stands in for ``make_vec_env``'s ``DummyVecEnv`` (the same results, :attr:`stands_in_for`):
    an evaluation on one of those is an evaluation on the same kind of env.

    Subclasses implement :meth:`_reset_copy` (the env's ``reset`` draws, in order),
    :meth:`_advance` (the dynamics of one step of every copy), :meth:`_observations` and
    :meth:`_step_results`.

    :param template: an unwrapped gymnasium env: its constants, spaces and renderer serve every copy.
    :param n_envs: copies.
    :param max_episode_steps: truncation length (``TimeLimit``'s).
    :param env_id: gymnasium id reported as the copies' ``spec`` (task names in the logs).
    :param observation_space: the copies' observation space (default: the template's).
    :param info_keywords: step-info keys copied into each episode's info at its end, as
        ``Monitor(info_keywords=...)`` does.
    """

    #: Attributes :meth:`get_attr` reads from this VecEnv rather than from the template env.
    own_attributes: tuple[str, ...] = ("spec", "info_keywords")
    #: The stock VecEnvs whose results this one gives (``TaskEvalCallback`` takes either for it).
    stands_in_for: tuple[type[VecEnv], ...] = (DummyVecEnv, SubprocVecEnv)

    def __init__(
        self,
        template: gym.Env,
        n_envs: int,
        max_episode_steps: int,
        env_id: str | None = None,
        observation_space: gym.spaces.Space | None = None,
        info_keywords: tuple[str, ...] = (),
    ) -> None:
        self._template = template
        super().__init__(n_envs, observation_space or template.observation_space, template.action_space)
        self.max_episode_steps = max_episode_steps
        self.info_keywords = info_keywords
        self.spec = gym.spec(env_id) if env_id is not None else None
        self.np_randoms: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n_envs)]
        self._steps = np.zeros(n_envs, dtype=np.int64)
        self._returns = [0.0] * n_envs
        self._t_start = time.time()
        self._actions: np.ndarray | None = None

    # --- what a subclass defines -------------------------------------------------------------

    def _reset_copy(self, i: int, rng: np.random.Generator) -> None:
        """Put copy ``i`` in its initial state, drawn from ``rng`` as the env's ``reset`` draws it."""
        raise NotImplementedError

    def _check_actions(self, actions: np.ndarray) -> None:
        """Raise if ``actions`` (one row per copy) are not valid for the env."""

    def _advance(self, actions: np.ndarray) -> None:
        """The dynamics of one step of every copy under ``actions``."""
        raise NotImplementedError

    def _observations(self) -> np.ndarray:
        """Every copy's current observation, one row each."""
        raise NotImplementedError

    def _step_results(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """After :meth:`_advance`: observations, float64 rewards, terminations and the env's own
        step infos, one per copy (before the time limit and auto-reset)."""
        raise NotImplementedError

    def _after_reset(self, i: int) -> None:
        """Hook: copy ``i`` was just reset (episode bookkeeping of a subclass)."""

    def _take_options(self, i: int, options: dict[str, Any]) -> None:
        """Hook: the options SB3's ``set_options`` gave copy ``i`` for its next :meth:`reset`,
        called for every copy before that reset resets any (empty options: none, or forget
        those taken). None are understood here, so any raises.

        :raises ValueError: options were given.
        """
        if options:
            raise ValueError(f"{type(self).__name__} takes no reset options, got {sorted(options)}")

    def _reset_info(self, i: int) -> dict[str, Any]:
        """The info the env's ``reset`` returns for copy ``i``."""
        return {}

    def _extra_state(self) -> dict[str, Any]:
        """A subclass's own state, for :meth:`get_state`."""
        return {}

    def _set_extra_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`_extra_state` returned."""

    # --- episodes ----------------------------------------------------------------------------

    def _seed_copy(self, i: int, seed: int) -> None:
        """Seed copy ``i`` as ``reset(seed=seed)`` seeds a gymnasium env: a fresh generator."""
        self.np_randoms[i], _ = seeding.np_random(seed)

    def _reset_env(self, i: int, seed: int | None) -> None:
        if seed is not None:
            self._seed_copy(i, seed)
        self._reset_copy(i, self.np_randoms[i])
        self._steps[i] = 0
        self._returns[i] = 0.0
        self._after_reset(i)

    # --- VecEnv API --------------------------------------------------------------------------

    def reset(self) -> VecEnvObs:
        # Every copy's options first, so a bad one leaves no copy reset and none holding options.
        try:
            for i in range(self.num_envs):
                self._take_options(i, self._options[i])
        except ValueError:
            for i in range(self.num_envs):
                self._take_options(i, {})
            raise
        for i in range(self.num_envs):
            self._reset_env(i, self._seeds[i])
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [self._reset_info(i) for i in range(self.num_envs)]
        return self._observations()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        self._check_actions(actions)
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        actions = self._actions
        assert actions is not None, "step_async must come first"
        self._advance(actions)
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
        """Everything the copies need to continue exactly: random generators, counters, the
        subclass's state."""
        return {
            "rng": [g.bit_generator.state for g in self.np_randoms],
            "steps": self._steps.copy(),
            "returns": list(self._returns),
            **self._extra_state(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`get_state` returned (from an env of the same task and ``n_envs``)."""
        if len(state["rng"]) != self.num_envs:
            raise ValueError(f"the saved env state is for a different task or number of envs than this {type(self).__name__}")
        for rng_state, rng in zip(state["rng"], self.np_randoms):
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
        raise ValueError(f"{type(self).__name__} does not render: build the gymnasium envs instead (vectorized=False)")

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"{type(self).__name__} copies share one template env: cannot set {attr_name!r} per env")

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
