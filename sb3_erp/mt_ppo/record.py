"""The iteration record of :class:`~sb3_erp.MultiTaskPPO` (the type is
:class:`sb3_erp.common.multitask.record.IterationRecord`, which callbacks in ``common`` read too)."""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.utils import safe_mean

from sb3_erp.common.multitask.record import ALONE, JUMPSTART, MAIN, IterationRecord
from sb3_erp.mt_ppo.task_state import TaskSlot

__all__ = [
    "ALONE",
    "JUMPSTART",
    "MAIN",
    "IterationRecord",
    "dump_logs",
    "episode_stats",
    "log_record",
    "new_record",
    "record_episodes",
]


def new_record(model: Any, phase: str, task: int | None, stats: Sequence[dict[str, float | None] | None]) -> IterationRecord:
    """The record of the iteration ``model`` has just completed.

    :param model: the algorithm, after its iteration count was advanced (its counters are read).
    :param phase: :data:`JUMPSTART`, :data:`MAIN` or :data:`ALONE`.
    :param task: the task trained, ``None`` when every task trained (MTPPO).
    :param stats: each task's episode statistics of the iteration, ``None`` where the task was
        not run.
    """
    metrics = ("return", "return_norm", *model.episode_info_keys, "success_rate")
    return IterationRecord.from_stats(model.iteration, model.num_episodes, model.num_timesteps, phase, task, stats, metrics)


def record_episodes(
    ep_info_buffer: deque,
    ep_success_buffer: deque,
    episodes: list[dict[str, Any]],
    successes: list[float],
    infos: list[dict[str, Any]],
    dones: np.ndarray | None = None,
) -> int:
    """A step's finished episodes into one task's SB3 buffers and its iteration's lists; how many.

    Given ``dones``, only the finished envs' infos are read: SB3 records a success only at
    an episode's end (never without ``dones``), and Monitor (and ``BatchedVecEnv``) report
    ``episode`` only there, so the result is SB3's without two dict lookups per env and step.
    """
    count = 0
    for i in range(len(infos)) if dones is None else np.asarray(dones).nonzero()[0]:
        info = infos[i]
        episode = info.get("episode")
        if episode is not None:
            ep_info_buffer.append(episode)
            episodes.append(episode)
            count += 1
        success = info.get("is_success")
        if success is not None and dones is not None:
            ep_success_buffer.append(success)
            successes.append(float(success))
    return count


def episode_stats(episodes: list[dict[str, Any]], successes: list[float], info_keys: Sequence[str]) -> dict[str, float | None]:
    """A rollout's record entries: the means over its finished episodes (``None``: none, or not reported)."""
    keys = {"return": "r", "return_norm": "r_norm", **{k: k for k in info_keys}}
    stats: dict[str, float | None] = {
        name: float(np.mean([e[key] for e in episodes])) if episodes and all(key in e for e in episodes) else None
        for name, key in keys.items()
    }
    # SB3's is_success, reported at an episode's end (Meta-World, goal envs, ...).
    stats["success_rate"] = float(np.mean(successes)) if successes else None
    return stats


def log_record(logger: Any, record: IterationRecord, names: Sequence[str], info_keys: Sequence[str]) -> None:
    """An iteration's record into SB3's logger: ``multitask/...`` and ``task/<name>/<key>``.

    :param logger: the model's logger.
    :param record: the iteration's record.
    :param names: the task names.
    :param info_keys: the step-info keys recorded per episode.
    """
    logger.record("multitask/iteration", record["iteration"])
    logger.record("multitask/episodes", record["episodes"])
    logger.record("multitask/trained_task", -1 if record["task"] is None else record["task"])  # -1: all
    logger.record("multitask/jumpstart", int(record["phase"] == JUMPSTART))
    for k, name in enumerate(names):
        for key in ("return", "return_norm", *info_keys, "success_rate", "erp"):
            if record.get(key) is not None and record[key][k] is not None:
                logger.record(f"task/{name}/{key}", record[key][k])


def dump_logs(model: Any, slot: TaskSlot, iteration: int) -> None:
    """SB3's ``OnPolicyAlgorithm.dump_logs`` with the ``rollout/`` entries from ``slot``'s task's
    last episodes (SB3 reads them from the algorithm's own buffers, which are no task's).

    :param model: the algorithm (its logger, counters and start time).
    :param slot: the task whose episodes are logged.
    :param iteration: the iteration logged as ``time/iterations`` (nothing when 0, as SB3).
    """
    elapsed = max((time.time_ns() - model.start_time) / 1e9, sys.float_info.epsilon)
    logger = model.logger
    if iteration > 0:
        logger.record("time/iterations", iteration, exclude="tensorboard")
    if len(slot.ep_info_buffer) > 0 and len(slot.ep_info_buffer[0]) > 0:
        logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in slot.ep_info_buffer]))
        logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in slot.ep_info_buffer]))
    logger.record("time/fps", int((model.num_timesteps - model._num_timesteps_at_start) / elapsed))
    logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
    logger.record("time/total_timesteps", model.num_timesteps, exclude="tensorboard")
    if len(slot.ep_success_buffer) > 0:
        logger.record("rollout/success_rate", safe_mean(slot.ep_success_buffer))
    logger.dump(step=model.num_timesteps)
