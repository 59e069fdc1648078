"""VecEnv pieces shared by the multi-task algorithm."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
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


def _innermost(venv: VecEnv) -> VecEnv:
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv


def get_env_state(venv: VecEnv) -> Any | None:
    """The state of the innermost env if it can save one (``get_state``), else ``None``."""
    inner = _innermost(venv)
    return inner.get_state() if hasattr(inner, "get_state") else None


def set_env_state(venv: VecEnv, state: Any) -> None:
    """Restore :func:`get_env_state`'s result into the same kind of env."""
    inner = _innermost(venv)
    if not hasattr(inner, "set_state"):
        raise TypeError(f"{type(inner).__name__} cannot restore a saved env state")
    inner.set_state(state)
