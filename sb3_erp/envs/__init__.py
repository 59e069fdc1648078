"""The paper's 2-, 3- and 4-DoF MuJoCo reachers, registered with gymnasium on import.

``import sb3_erp.envs`` registers ``sb3_erp/Reacher2DoF-v0``, ``sb3_erp/Reacher3DoF-v0`` and
``sb3_erp/Reacher4DoF-v0`` (50-step episodes), so rl-zoo3's ``--gym-packages sb3_erp.envs`` works.

Shared observation layout (:data:`REACHER_LAYOUT`, 16 values, the 4-DoF arm's)::

    index  0-3   cos(q_1..q_4)        zeros for the links an arm does not have
    index  4-7   sin(q_1..q_4)        zeros for missing links
    index  8-9   target x, y
    index 10-13  joint velocities     zeros for missing links
    index 14-15  fingertip - target x, y
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from sb3_erp.common.multitask.vec_env import FastDummyVecEnv
from sb3_erp.envs.reacher_layout import reacher_observation_layout
from sb3_erp.envs.wrappers import PadObservation, padding_index

#: What the MuJoCo reacher's module defines: imported when first asked for, so that the library
#: imports (and trains on any gymnasium task) without MuJoCo installed.
_REACHER_MODULE_NAMES = ("NLinkReacherEnv", "reacher_mjcf")


def __getattr__(name: str) -> Any:
    if name in _REACHER_MODULE_NAMES:
        from sb3_erp.envs import reacher

        return getattr(reacher, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


REACHER_DOFS = (2, 3, 4)
MAX_DOF = max(REACHER_DOFS)
#: The layout every reacher is padded onto: the 4-DoF arm's.
REACHER_LAYOUT: dict[str, int] = reacher_observation_layout(MAX_DOF)
EPISODE_STEPS = 50
#: Step-info keys that SB3's Monitor copies into each episode's info (the paper's metrics).
EPISODE_INFO_KEYS = ("distance", "path_deviation")
#: Offset between the seeds of consecutive tasks, so the tasks' env seeds never overlap.
TASK_SEED_STRIDE = 10_000


def monitor_kwargs(env_id: str) -> dict[str, Any] | None:
    """SB3 Monitor's keyword arguments for ``env_id``: the reachers' episode metrics
    (:data:`EPISODE_INFO_KEYS`) for our reachers, nothing for other envs (whose infos lack them)."""
    reachers = {reacher_id(d) for d in REACHER_DOFS}
    return {"info_keywords": EPISODE_INFO_KEYS} if env_id in reachers else None


def reacher_id(dof: int) -> str:
    """Gymnasium id of the ``dof``-link reacher."""
    return f"sb3_erp/Reacher{dof}DoF-v0"


for _dof in REACHER_DOFS:
    if reacher_id(_dof) not in gym.registry:
        gym.register(
            id=reacher_id(_dof),
            entry_point="sb3_erp.envs.reacher:NLinkReacherEnv",
            max_episode_steps=EPISODE_STEPS,
            reward_threshold=-3.75 if _dof == 2 else None,
            kwargs={"n_links": _dof},
        )


def make_reacher_tasks(
    n_envs: int = 8,
    seed: int = 0,
    dofs: Sequence[int] = (2, 3, 4),
    vec_env_cls: type[DummyVecEnv] | type[SubprocVecEnv] = DummyVecEnv,
    env_kwargs: dict[str, Any] | None = None,
    vectorized: bool = True,
) -> list[VecEnv]:
    """One SB3 VecEnv per arm, observations padded onto :data:`REACHER_LAYOUT`.

    Without ``vectorized``, each VecEnv wraps every copy in SB3's ``Monitor`` (episode returns for the logger, plus the
    final ``distance`` and ``path_deviation`` of each episode) and the padding wrapper; its action
    space is that arm's (``dof`` values). Env ``j`` of task ``k`` is seeded with ``seed + k * TASK_SEED_STRIDE + j``.

    :param n_envs: parallel copies per arm.
    :param seed: base seed.
    :param dofs: the arms to build, by number of links (each at most 4).
    :param vec_env_cls: SB3 VecEnv class.
    :param env_kwargs: extra keyword arguments for every :class:`NLinkReacherEnv`.
    :param vectorized: use :class:`~sb3_erp.envs.vec_reacher.ReacherVecEnv`, which steps all
        copies in one loop and gives the same results as the gymnasium stack (``vec_env_cls`` is
        then unused); ``False`` builds SB3's ``make_vec_env`` stack of gymnasium envs.
    :return: a list of VecEnvs, in the order of ``dofs``.
    """
    bad = [d for d in dofs if d not in REACHER_DOFS]
    if bad:
        raise ValueError(f"dofs must be among {REACHER_DOFS} (the padding layout is the {MAX_DOF}-DoF arm's), got {bad}")
    if vectorized:
        from sb3_erp.envs.vec_reacher import ReacherVecEnv

        envs: list[VecEnv] = []
        for k, dof in enumerate(dofs):
            venv = ReacherVecEnv(dof, n_envs, REACHER_LAYOUT, EPISODE_STEPS, env_id=reacher_id(dof), env_kwargs=env_kwargs)
            venv.seed(seed + k * TASK_SEED_STRIDE)
            envs.append(venv)
        return envs
    return [
        make_vec_env(
            reacher_id(dof),
            n_envs=n_envs,
            seed=seed + k * TASK_SEED_STRIDE,
            vec_env_cls=vec_env_cls,
            env_kwargs=env_kwargs,
            monitor_kwargs={"info_keywords": EPISODE_INFO_KEYS},
            wrapper_class=PadObservation,
            wrapper_kwargs={"target_layout": REACHER_LAYOUT},
        )
        for k, dof in enumerate(dofs)
    ]


def make_task_vec_env(
    env_id: str,
    n_envs: int,
    seed: int | None = None,
    vectorized: bool = True,
    env_kwargs: dict[str, Any] | None = None,
    metaworld_fast: bool = True,
) -> VecEnv:
    """One task's VecEnv from a gymnasium id, its copies seeded ``seed, seed + 1, ...``.

    With ``vectorized``, the ids of :data:`~sb3_erp.envs.vectorized.VECTORIZED_ENVS` (the
    MuJoCo pendulums, CartPole, Acrobot) are batched VecEnvs that give the gymnasium stack's results exactly and
    save their state in checkpoints, and any other id is SB3's ``make_vec_env`` in a
    :class:`~sb3_erp.common.multitask.vec_env.FastDummyVecEnv`; without it, SB3's ``make_vec_env`` stack in
    its own ``DummyVecEnv``, as a user without sb3-erp would build it (the naive baseline).
    ``Meta-World/<task>`` ids are :func:`~sb3_erp.envs.metaworld.make_metaworld_tasks`'s envs:
    with ``vectorized`` and ``metaworld_fast`` its ``MetaWorldVecEnv``, else metaworld's own envs
    (in SB3's ``DummyVecEnv`` without ``vectorized``).

    :param env_id: a registered gymnasium id.
    :param n_envs: copies.
    :param seed: base seed (``None``: random).
    :param vectorized: batched or fast VecEnvs rather than SB3's plain stack.
    :param env_kwargs: keyword arguments of ``gym.make``.
    :param metaworld_fast: Meta-World ids on ``MetaWorldVecEnv`` (with ``vectorized``).
    """
    from sb3_erp.envs import metaworld

    if metaworld.is_metaworld_id(env_id):
        if vectorized and metaworld_fast:
            return metaworld.make_metaworld_tasks([env_id], n_envs, seed=seed, **(env_kwargs or {}))[0]
        return metaworld.make_metaworld_tasks(
            [env_id], n_envs, seed=seed, vec_env_cls=FastDummyVecEnv if vectorized else DummyVecEnv, **(env_kwargs or {})
        )[0]
    if vectorized:
        from sb3_erp.envs.vectorized import VECTORIZED_ENVS, make_vectorized

        if env_id in VECTORIZED_ENVS:
            return make_vectorized(env_id, n_envs, seed=seed, env_kwargs=env_kwargs)
    return make_vec_env(
        env_id,
        n_envs=n_envs,
        seed=seed,
        env_kwargs=env_kwargs,
        monitor_kwargs=monitor_kwargs(env_id),
        vec_env_cls=FastDummyVecEnv if vectorized else DummyVecEnv,
    )


__all__ = [
    "EPISODE_INFO_KEYS",
    "EPISODE_STEPS",
    "MAX_DOF",
    "REACHER_DOFS",
    "REACHER_LAYOUT",
    "NLinkReacherEnv",
    "PadObservation",
    "make_reacher_tasks",
    "make_task_vec_env",
    "monitor_kwargs",
    "padding_index",
    "reacher_id",
    "reacher_mjcf",
    "reacher_observation_layout",
]
