"""VecEnv pieces shared by the multi-task algorithm."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecCheckNan, VecEnv, VecEnvWrapper, VecNormalize
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn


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
        for i in np.flatnonzero(dones):
            episode = infos[i].get("episode")
            if episode is not None:
                episode["r_norm"] = float(self._sums[i])
            self._sums[i] = 0.0
        return obs, rewards, dones, infos


class VecCheckFinite(VecCheckNan):
    """SB3's ``VecCheckNan``, checking each array with one ``isfinite`` call per step.

    SB3's own check (``isnan`` and ``isinf`` per array, with its error message) runs only when
    something is not finite or is not a numpy array, so errors and warnings are SB3's.

    :param venv: the vectorised environment.
    :param raise_exception: raise on NaN or inf instead of warning.
    :param warn_once: warn only once (without ``raise_exception``).
    :param check_inf: also look for inf (otherwise NaN only).
    """

    def _check_val(self, event: str, **kwargs: Any) -> None:
        for value in kwargs.values():
            if not isinstance(value, np.ndarray) or (value.dtype.kind == "f" and not np.isfinite(value).all()):
                super()._check_val(event, **kwargs)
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
        self.update_from_moments(mean, var, count)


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
