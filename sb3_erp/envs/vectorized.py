"""The gymnasium ids sb3-erp steps as batched VecEnvs (equal to SB3's ``make_vec_env`` stack)."""

from __future__ import annotations

from typing import Any

from sb3_erp.envs.vec_batched import BatchedVecEnv
from sb3_erp.envs.vec_classic import CLASSIC_ENVS

try:
    from sb3_erp.envs.vec_pendulums import PENDULUM_ENVS
except ModuleNotFoundError as exc:  # without MuJoCo its pendulums cannot be made at all, batched or not
    if exc.name != "mujoco":
        raise
    PENDULUM_ENVS = {}

#: The gymnasium ids :func:`make_vectorized` builds, and their classes.
VECTORIZED_ENVS: dict[str, type[BatchedVecEnv]] = {**PENDULUM_ENVS, **CLASSIC_ENVS}


def make_vectorized(
    env_id: str, n_envs: int, seed: int | None = None, env_kwargs: dict[str, Any] | None = None
) -> BatchedVecEnv:
    """The batched VecEnv of ``env_id`` (one of :data:`VECTORIZED_ENVS`), seeded as
    ``make_vec_env(env_id, n_envs, seed)`` seeds its copies (copy ``i`` with ``seed + i``).

    :param env_id: a gymnasium id among :data:`VECTORIZED_ENVS`.
    :param n_envs: copies.
    :param seed: base seed (``None``: random, as SB3's).
    :param env_kwargs: keyword arguments of ``gym.make``.
    """
    if env_id not in VECTORIZED_ENVS:
        raise KeyError(f"no batched VecEnv for {env_id!r}; batched: {sorted(VECTORIZED_ENVS)}")
    venv = VECTORIZED_ENVS[env_id](n_envs, env_kwargs=env_kwargs)  # type: ignore[call-arg]
    venv.seed(seed)
    return venv
