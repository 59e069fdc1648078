"""Checkpoints that survive a kill, and a clean stop on SIGINT / SIGTERM."""

from __future__ import annotations

import io
import os
import signal
import zipfile
from pathlib import Path
from types import FrameType
from typing import Any

from sb3_erp.common.callbacks import MultiTaskCallback


class CheckpointError(ValueError):
    """A checkpoint or model file that cannot be used: missing, truncated, corrupt or foreign."""


def atomic_save(model: Any, path: str | Path) -> None:
    """Save ``model`` to ``path`` so that a kill at any moment leaves either the old file or the new.

    The model is serialised in memory, written to a temporary file beside ``path``, flushed to
    disk and renamed over ``path`` (``os.replace`` is atomic on POSIX and Windows).

    :param model: an SB3 model (``save`` accepts a file object).
    :param path: the checkpoint file.
    """
    path = Path(path)
    buffer = io.BytesIO()
    model.save(buffer)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(buffer.getvalue())
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def check_model_file(path: str | Path) -> None:
    """Raise :class:`CheckpointError` unless ``path`` is a complete SB3 model archive.

    SB3's loader would otherwise fail deep inside ``zipfile`` or ``torch.load`` (or, for a file
    cut inside a member, load partly): a zip's CRCs tell a truncated or altered file up front.

    :param path: the model or checkpoint file.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such model file")
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise CheckpointError(f"{path}: not a readable model archive (truncated or corrupt?): {exc}") from None
    if bad is not None:
        raise CheckpointError(f"{path}: corrupt member {bad!r} (CRC mismatch)")
    missing = {"data", "policy.pth", "policy.optimizer.pth"} - names
    if missing:
        raise CheckpointError(f"{path}: not an SB3 model archive, missing {sorted(missing)}")


class CheckpointEvery(MultiTaskCallback):
    """Write a checkpoint (atomically) every ``every`` iterations.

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

    def _on_iteration_end(self, record: dict[str, Any]) -> bool:
        if record["iteration"] % self.every == 0:
            atomic_save(self.model, self.path)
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

    def _on_iteration_end(self, record: dict[str, Any]) -> bool:
        return self.received is None

    def _on_training_end(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
