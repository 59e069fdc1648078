"""The fused engine as one backend: numpy rollouts and updates behind the calls SB3's loops take."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback

from sb3_erp.mt_ppo.fused.rollout import FusedRollout
from sb3_erp.mt_ppo.fused.shared_update import FusedSharedUpdate
from sb3_erp.mt_ppo.fused.support import fused_train
from sb3_erp.mt_ppo.fused.update import FusedPPOUpdate
from sb3_erp.mt_ppo.task_state import StepRecorder, TaskSlot

if TYPE_CHECKING:
    # The algorithm these serve, named by SB3's class: the fused path does not import its owner.
    from stable_baselines3 import PPO


class FusedBackend:
    """The fused rollouts (:class:`~sb3_erp.mt_ppo.fused.rollout.FusedRollout`) and updates
    (:class:`~sb3_erp.mt_ppo.fused.update.FusedPPOUpdate`, and
    :class:`~sb3_erp.mt_ppo.fused.shared_update.FusedSharedUpdate` for a shared network) of one
    model, with the calls of :class:`~sb3_erp.mt_ppo.sb3_backend.SB3Backend`: the same steps,
    callbacks and random draws, results equal to float32 rounding. Its stacked-network layouts are
    cached across calls (the rollout and the update share them).

    ``canonical``: the modules stacked in task order for every task (the layout a side-by-side
    evaluation shares, ``batched_evaluation``), set when the backend is chosen.
    """

    name = "fused"
    reason = None

    def __init__(self) -> None:
        self.update = FusedPPOUpdate()
        self.rollout = FusedRollout(self.update)
        self.shared_update = FusedSharedUpdate()
        self.canonical = False

    def collect(
        self, algorithm: PPO, slot: TaskSlot, record: StepRecorder, callback: BaseCallback, n_rollout_steps: int
    ) -> bool:
        """:meth:`FusedRollout.collect` of ``slot``'s task.

        :param algorithm: the algorithm, its policy on the task.
        :param slot: the task's state (advanced in place).
        :param record: records each step's finished episodes.
        :param callback: the callbacks.
        :param n_rollout_steps: steps per env.
        """
        return self.rollout.collect(algorithm, slot, record, callback, n_rollout_steps, self.canonical)

    def collect_lockstep(
        self,
        algorithm: PPO,
        tasks: list[int],
        slots: list[TaskSlot],
        records: list[StepRecorder],
        callback: BaseCallback,
        n_rollout_steps: int,
        rollouts: int,
    ) -> bool:
        """:meth:`FusedRollout.collect_lockstep`: ``tasks`` rolled out side by side.

        :param algorithm: the algorithm.
        :param tasks: the tasks.
        :param slots: their states (advanced in place).
        :param records: their recorders.
        :param callback: the callbacks.
        :param n_rollout_steps: steps per env and rollout.
        :param rollouts: rounds.
        """
        return self.rollout.collect_lockstep(algorithm, tasks, slots, records, callback, n_rollout_steps, rollouts)

    def train(self, algorithm: PPO, rollout_buffer: RolloutBuffer, action_space: Any = None) -> None:
        """:meth:`FusedPPOUpdate.train` of the task the policy selected, with ``PPO.train``'s bookkeeping.

        :param algorithm: the algorithm.
        :param rollout_buffer: the task's buffer.
        :param action_space: unused (the buffer's actions are the task's).
        """
        fused_train(algorithm, self.update.train, rollout_buffer, canonical=self.canonical)

    def train_joint(self, algorithm: PPO, rollout_buffer: RolloutBuffer, action_space: spaces.Space | None = None) -> None:
        """:meth:`FusedSharedUpdate.train` on the joint buffer of every task (MTPPO).

        :param algorithm: the algorithm.
        :param rollout_buffer: the joint buffer.
        :param action_space: unused (the padded actions).
        """
        fused_train(algorithm, self.shared_update.train, rollout_buffer)
