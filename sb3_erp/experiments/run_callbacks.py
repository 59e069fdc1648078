"""The callbacks a run folder's training adds: a checkpoint after every iteration, and a clean
stop on SIGINT or SIGTERM (the iteration in progress finishes, then the checkpoint is written)."""

from __future__ import annotations

import signal
from pathlib import Path
from types import FrameType
from typing import Any

from sb3_erp.common.multitask.callbacks import MultiTaskCallback
from sb3_erp.common.multitask.record import IterationRecord


class CheckpointEvery(MultiTaskCallback):
    """Write a checkpoint (``MultiTaskPPO.save_checkpoint``, atomically) every ``every`` iterations.

    :param path: the checkpoint file.
    :param every: iterations between checkpoints; 1 loses at most the iteration in progress.
    :param verbose: verbosity.
    """

    def __init__(self, path: str | Path, every: int = 1, verbose: int = 0) -> None:
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.path = Path(path)
        self.every = every

    def _on_iteration_end(self, record: IterationRecord) -> bool:
        if record["iteration"] % self.every == 0:
            self.model.save_checkpoint(self.path)
        return True


class StopOnSignal(MultiTaskCallback):
    """On SIGINT or SIGTERM, let the current iteration finish, then stop training.

    A second signal of the same kind is handled by the previous handler (e.g. Ctrl-C twice
    interrupts at once). Handlers are installed when training starts and restored at its end.

    :param verbose: verbosity.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None:
            signal.signal(signum, self._previous.get(signum, signal.SIG_DFL))
            signal.raise_signal(signum)
            return
        self.received = signum
        print(
            f"\nsb3-erp: got {signal.Signals(signum).name}: finishing the current iteration, then saving a checkpoint",
            flush=True,
        )

    def _on_training_start(self) -> None:
        for sig in self.SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handle)

    def _on_iteration_end(self, record: IterationRecord) -> bool:
        return self.received is None

    def _on_training_end(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
