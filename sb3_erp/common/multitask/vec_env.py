"""VecEnv pieces shared by the multi-task algorithm."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan, VecEnv, VecEnvWrapper, VecNormalize
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn
from stable_baselines3.common.vec_env.util import dict_to_obs

try:  # the clip ufunc itself, which np.clip reaches through three Python layers
    from numpy._core.umath import clip as clip_ufunc
except ImportError:  # numpy < 2
    from numpy.core.umath import clip as clip_ufunc


def declared_info_keys(envs: list[VecEnv]) -> list[str]:
    """The step-info keys the envs copy into each episode's info at its end, in order of first
    appearance: SB3's ``Monitor(info_keywords=...)`` of each task's first copy, or the
    ``info_keywords`` of a batched VecEnv (``sb3_erp.envs.vec_batched.BatchedVecEnv``).

    :param envs: the tasks' VecEnvs (below any normalisation).
    """
    keys: list[str] = []
    for env in envs:
        try:
            declared = env.get_attr("info_keywords", indices=[0])[0]
        except (AttributeError, IndexError):  # no Monitor, or one without the attribute
            declared = ()
        keys += [key for key in declared or () if key not in keys]
    return keys


class VecEpisodeReturn(VecEnvWrapper):
    """Add each episode's sum of the rewards seen *here* to SB3's episode info as ``r_norm``.

    Placed outside ``VecNormalize``, this is the episode's normalised (and clipped) return, the
    quantity the paper fits ERP to; SB3's ``Monitor`` (inside) keeps the raw return in ``r``.

    :param venv: the vectorised environment, whose copies are wrapped in SB3's ``Monitor``.
    """

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self._sums = np.zeros(self.num_envs, dtype=np.float64)

    def reset(self) -> np.ndarray:
        self._sums[:] = 0.0
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        self._sums += rewards
        for i in dones.nonzero()[0]:
            episode = infos[i].get("episode")
            if episode is not None:
                episode["r_norm"] = float(self._sums[i])
            self._sums[i] = 0.0
        return obs, rewards, dones, infos


class VecCheckFinite(VecCheckNan):
    """SB3's ``VecCheckNan``, checking each float array with one sum per step.

    SB3's own check (``isnan`` and ``isinf`` per array, with its error message) runs only when a
    sum is not finite or a value is not a numpy array, so errors and warnings are SB3's.

    Given ``task``, SB3's error names the task that produced the value.

    :param venv: the vectorised environment.
    :param raise_exception: raise on NaN or inf instead of warning.
    :param warn_once: warn only once (without ``raise_exception``).
    :param check_inf: also look for inf (otherwise NaN only).
    :param task: the name of the task whose env this is (``None``: no name in the message).
    """

    def __init__(
        self,
        venv: VecEnv,
        raise_exception: bool = False,
        warn_once: bool = True,
        check_inf: bool = True,
        task: str | None = None,
    ) -> None:
        super().__init__(venv, raise_exception=raise_exception, warn_once=warn_once, check_inf=check_inf)
        self.task = task

    def _check_val(self, event: str, **kwargs: Any) -> None:
        for value in kwargs.values():
            # A sum is finite only if every term is (a finite sum that overflows, which would need
            # values near 1e308, only sends the step through SB3's exact check, which passes it).
            if not isinstance(value, np.ndarray) or (
                value.dtype.kind == "f" and not math.isfinite(np.add.reduce(value, axis=None))
            ):
                try:
                    super()._check_val(event, **kwargs)
                except ValueError as exc:
                    if self.task is None:
                        raise
                    raise ValueError(f"task {self.task!r}: {exc}") from None
                return


class FastRunningMeanStd(RunningMeanStd):
    """SB3's ``RunningMeanStd`` whose ``update`` calls numpy's reductions directly.

    ``np.mean`` and ``np.var`` are ``add.reduce`` and a division wrapped in Python checks that
    cost more than the arithmetic at 8 envs; this computes the same operations in the same
    order, so the statistics are bit for bit SB3's (``tests/test_vec_env.py``).
    """

    @classmethod
    def like(cls, rms: RunningMeanStd) -> FastRunningMeanStd:
        """A copy of ``rms`` (same mean, variance and count) of this class."""
        fast = cls(epsilon=1.0, shape=np.shape(rms.mean))
        fast.mean, fast.var, fast.count = rms.mean, rms.var, rms.count
        return fast

    def update(self, arr: np.ndarray) -> None:
        count = arr.shape[0]
        mean = np.add.reduce(arr, axis=0) / count
        deviation = arr - mean
        var = np.add.reduce(np.multiply(deviation, deviation, out=deviation), axis=0) / count
        if arr.dtype == np.float64 and arr.ndim == 1:
            self._update_scalar(float(mean), float(var), count)
        else:
            self.update_from_moments(mean, var, count)

    def _update_scalar(self, batch_mean: float, batch_var: float, batch_count: int) -> None:
        """``update_from_moments`` for scalar statistics (VecNormalize's returns) in Python floats:
        the same IEEE double operations in the same order as numpy's on 0-d values, at a fraction
        of their cost; the results are stored as the ``np.float64`` SB3's code leaves there."""
        mean, var, count = float(self.mean), float(self.var), self.count
        delta = batch_mean - mean
        tot_count = count + batch_count
        new_mean = mean + delta * batch_count / tot_count
        m_a = var * count
        m_b = batch_var * batch_count
        m_2 = m_a + m_b + (delta * delta) * count * batch_count / (count + batch_count)
        self.mean = np.float64(new_mean)
        self.var = np.float64(m_2 / (count + batch_count))
        self.count = batch_count + count


class FastVecNormalize(VecNormalize):
    """SB3's ``VecNormalize`` with a leaner step for array observations, bit for bit the same.

    At 8 envs SB3's step costs more in Python than in arithmetic: a ``deepcopy`` of the
    observations that the normalised array replaces anyway, ``np.clip``'s dispatch layers and a
    Python loop over every env for terminal observations. This one makes the same numpy
    operations in the same order without them (``tests/test_vec_env.py`` compares it with SB3's
    over whole episodes). Dict observations go through SB3's code unchanged. Being a
    ``VecNormalize``, it saves, loads and syncs as one.

    :param venv: the vectorised environment.
    :param kwargs: ``VecNormalize``'s arguments (``gamma``, ``clip_obs``, ``norm_reward``...).
    """

    def __init__(self, venv: VecEnv, **kwargs: Any) -> None:
        super().__init__(venv, **kwargs)
        fast_statistics(self)

    def step_wait(self) -> VecEnvStepReturn:
        if not isinstance(self.obs_rms, RunningMeanStd):
            return super().step_wait()
        obs, rewards, dones, infos = self.venv.step_wait()
        self.old_obs = obs
        self.old_reward = rewards
        if self.training and self.norm_obs:
            self.obs_rms.update(obs)
        obs = self.normalize_obs(obs)
        if self.training:
            self._update_reward(rewards)
        rewards = self.normalize_reward(rewards)
        for idx in dones.nonzero()[0]:
            if "terminal_observation" in infos[idx]:
                infos[idx]["terminal_observation"] = self.normalize_obs(infos[idx]["terminal_observation"])
        self.returns[dones] = 0
        return obs, rewards, dones, infos

    def normalize_obs(self, obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray | dict[str, np.ndarray]:
        if not (self.norm_obs and isinstance(obs, np.ndarray) and isinstance(self.obs_rms, RunningMeanStd)):
            return super().normalize_obs(obs)
        normalized = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return clip_ufunc(normalized, -self.clip_obs, self.clip_obs, out=normalized).astype(np.float32)

    def normalize_reward(self, reward: np.ndarray) -> np.ndarray:
        if self.norm_reward:
            reward = reward / np.sqrt(self.ret_rms.var + self.epsilon)
            clip_ufunc(reward, -self.clip_reward, self.clip_reward, out=reward)
        return reward.astype(np.float32)


def fast_statistics(normalizer: VecNormalize) -> None:
    """Give ``normalizer`` :class:`FastRunningMeanStd` statistics (same values)."""
    normalizer.obs_rms = FastRunningMeanStd.like(normalizer.obs_rms)  # type: ignore[assignment]
    normalizer.ret_rms = FastRunningMeanStd.like(normalizer.ret_rms)


def get_env_state(venv: VecEnv) -> Any | None:
    """The state of the innermost env if it can save one (``get_state``), else ``None``."""
    inner = venv.unwrapped
    return inner.get_state() if hasattr(inner, "get_state") else None


def set_env_state(venv: VecEnv, state: Any) -> None:
    """Restore :func:`get_env_state`'s result into the same kind of env."""
    inner = venv.unwrapped
    if not hasattr(inner, "set_state"):
        raise TypeError(f"{type(inner).__name__} cannot restore a saved env state")
    inner.set_state(state)


class FastDummyVecEnv(DummyVecEnv):
    """SB3's ``DummyVecEnv`` returning a shallow copy of each info dict instead of a ``deepcopy``
    of the whole list (10% of a CartPole + Acrobot iteration), and copies of the observation
    buffers without ``deepcopy``. Safe for envs that return a fresh
    info dict and fresh observation arrays at every step, as gymnasium's do; ``MultiTaskPPO`` and
    ``sb3-erp train`` use it only for the envs they make from ids.
    """

    def _obs_from_buf(self) -> VecEnvObs:
        # A copy of each buffer array, as SB3's deepcopy of the dict of arrays makes, without
        # deepcopy's generic machinery (4 us a step).
        return dict_to_obs(self.observation_space, type(self.buf_obs)((k, v.copy()) for k, v in self.buf_obs.items()))

    def step_wait(self) -> VecEnvStepReturn:
        # SB3's loop, unchanged but for the copy of the infos at the end.
        for env_idx in range(self.num_envs):
            obs, self.buf_rews[env_idx], terminated, truncated, self.buf_infos[env_idx] = self.envs[env_idx].step(  # type: ignore[assignment]
                self.actions[env_idx]
            )
            self.buf_dones[env_idx] = terminated or truncated
            self.buf_infos[env_idx]["TimeLimit.truncated"] = truncated and not terminated
            if self.buf_dones[env_idx]:
                self.buf_infos[env_idx]["terminal_observation"] = obs
                obs, self.reset_infos[env_idx] = self.envs[env_idx].reset()
            self._save_obs(env_idx, obs)
        return self._obs_from_buf(), np.copy(self.buf_rews), np.copy(self.buf_dones), [dict(i) for i in self.buf_infos]
