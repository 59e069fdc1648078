"""A run folder belongs to one run: what is in it, and a lock while a training writes it.

``sb3-erp train`` and ``reproduce`` refuse to start a run into a folder that holds another one
(``--resume`` continues it, ``--overwrite`` replaces it), and hold :class:`RunLock` while they
write, so that two processes can never interleave their rows in one ``metrics.csv``.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Any

CONFIG = "config.yml"
RUN_INFO = "run_info.json"
METRICS = "metrics.csv"
CHECKPOINT = "checkpoint.ckpt"
#: The checkpoint of earlier versions: an SB3 archive (``MultiTaskPPO.save``).
LEGACY_CHECKPOINT = "checkpoint.zip"
FINAL_MODEL = "final_model.zip"
LOCK = ".lock"
#: What a run writes into its folder (``--overwrite`` removes exactly these).
RUN_FILES = (CONFIG, RUN_INFO, METRICS, CHECKPOINT, LEGACY_CHECKPOINT, FINAL_MODEL)
RUN_FOLDERS = ("best", "sb3_logs")
RUN_FOLDER_GLOBS = ("best_at_*",)


class RunFolderError(RuntimeError):
    """A run folder that cannot be used as asked: it holds another run, is locked, or cannot be resumed."""


def has_checkpoint(out: str | Path) -> bool:
    """Whether the run in ``out`` can be continued with ``--resume``."""
    return (Path(out) / CHECKPOINT).is_file() or (Path(out) / LEGACY_CHECKPOINT).is_file()


def is_finished(out: str | Path) -> bool:
    """Whether the run in ``out`` has completed (its final model is written last)."""
    return (Path(out) / FINAL_MODEL).is_file()


def metric_rows(out: str | Path) -> int:
    """Rows (iterations) in ``out``'s ``metrics.csv``, 0 if there is none."""
    path = Path(out) / METRICS
    if not path.is_file():
        return 0
    with open(path, "rb") as f:
        return max(0, sum(1 for line in f if line.strip()) - 1)


def holds_run(out: str | Path) -> bool:
    """Whether ``out`` holds (part of) a run: its config, metrics or a checkpoint."""
    out = Path(out)
    return any((out / name).exists() for name in RUN_FILES)


def describe_run(out: str | Path) -> str:
    """A one-line description of the run in ``out``, for error messages."""
    out = Path(out)
    parts = []
    if (out / CONFIG).is_file():
        import yaml

        try:
            config = yaml.safe_load((out / CONFIG).read_text())
        except (OSError, yaml.YAMLError):  # a damaged config.yml still leaves the rest to describe
            config = None
        if isinstance(config, dict):
            selection = config.get("task_selection", "erp")
            parts.append(f"{config.get('policy', '?')} with {selection} task selection, seed {config.get('seed', '?')}")
            budget = [
                f"{config[k]:,} {unit}" for k, unit in (("n_episodes", "episodes"), ("n_timesteps", "steps")) if config.get(k)
            ]
            parts.append(f"budget {' or '.join(budget) or '?'}")
        else:
            parts.append(f"unreadable {CONFIG}")
    parts.append(f"{metric_rows(out)} iterations in {METRICS}")
    parts.append("finished" if is_finished(out) else "with a checkpoint" if has_checkpoint(out) else "no checkpoint")
    return ", ".join(parts)


def clear_run(out: str | Path) -> None:
    """Remove what a run wrote into ``out`` (and nothing else: other files stay)."""
    out = Path(out)
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    folders = [out / name for name in RUN_FOLDERS] + [p for g in RUN_FOLDER_GLOBS for p in out.glob(g)]
    for folder in folders:
        if folder.is_dir():
            shutil.rmtree(folder)


def _process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (Linux ``/proc``), to tell a live holder from a reused pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class RunLock:
    """An exclusive lock on a run folder while a training writes it: the file ``<out>/.lock``,
    created atomically (``O_CREAT | O_EXCL``) and holding the holder's pid, host and start.

    A lock whose holder is gone (same host, no such process, or the pid reused by a later
    process) is taken over; a live holder, or one on another host, gives :class:`RunFolderError`.

    :param out: the run folder.
    """

    def __init__(self, out: str | Path) -> None:
        self.path = Path(out) / LOCK
        self.held = False

    def _mine(self) -> dict[str, Any]:
        pid = os.getpid()
        return {"pid": pid, "host": socket.gethostname(), "process_start": _process_start(pid), "since": time.time()}

    def _holder(self) -> dict[str, Any] | None:
        try:
            holder = json.loads(self.path.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {}
        return holder if isinstance(holder, dict) else {}

    def _is_stale(self, holder: dict[str, Any]) -> bool:
        if holder.get("host") != socket.gethostname() or not isinstance(holder.get("pid"), int):
            return False
        pid = holder["pid"]
        if not _alive(pid):
            return True
        start = holder.get("process_start")
        return start is not None and _process_start(pid) not in (None, start)

    def acquire(self) -> None:
        """Take the lock, or raise :class:`RunFolderError` naming its holder."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = self._holder()
                if holder is None:
                    continue  # released meanwhile
                if holder and self._is_stale(holder):
                    # Take over: rename it away first, so only one of several contenders removes it.
                    stale = self.path.with_name(f"{LOCK}.stale.{os.getpid()}")
                    try:
                        os.replace(self.path, stale)
                        stale.unlink()
                    except FileNotFoundError:
                        pass
                    continue
                raise RunFolderError(self._locked_message(holder)) from None
            with os.fdopen(fd, "w") as f:
                json.dump(self._mine(), f)
            self.held = True
            return
        raise RunFolderError(self._locked_message(self._holder() or {}))

    def in_use(self) -> bool:
        """Whether another process holds the lock: a live holder on this host, any holder on another
        (whose liveness cannot be checked here), or an unreadable lock file; a stale lock is free."""
        holder = self._holder()
        if holder is None:
            return False
        if not holder:
            return True
        if holder.get("host") == socket.gethostname() and holder.get("pid") == os.getpid():
            return False  # this process's own
        return not self._is_stale(holder)

    def _locked_message(self, holder: dict[str, Any]) -> str:
        folder = self.path.parent
        if not holder:
            return f"{folder} is locked ({self.path} exists but is unreadable); if no training runs there, delete it"
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(holder.get("since", 0)))
        where = f"process {holder.get('pid')} on host {holder.get('host')} since {since}"
        if holder.get("host") != socket.gethostname():
            return f"{folder} is in use by {where}; if that process is gone, delete {self.path}"
        return f"{folder} is in use by {where}: another training is writing this run"

    def release(self) -> None:
        """Give the lock back (only if this process holds it)."""
        if self.held:
            holder = self._holder()
            if holder and holder.get("pid") == os.getpid():
                self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> RunLock:
        self.acquire()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.release()


def run_command(method: str, seed: int, run_dir: Path, config: str, episodes: int | None) -> list[str]:
    """The ``sb3-erp train`` command line of one run.

    A run with a checkpoint is resumed, stating the method, seed and config it should have (so
    that a folder holding another run is an error, not continued); a run that started but never
    wrote a row of metrics is started again (``--overwrite``: nothing of it is lost); any other
    folder gets a new run, which ``train`` refuses if the folder holds one.
    """
    base = [sys.executable, "-m", "sb3_erp.experiments.cli", "train", "--no-progress", "--method", method, "--seed", str(seed)]
    base += ["--config", config]
    if has_checkpoint(run_dir):
        return [*base, "--resume", str(run_dir)]
    cmd = [*base, "--out", str(run_dir)]
    if holds_run(run_dir) and metric_rows(run_dir) == 0:
        cmd.append("--overwrite")
    return cmd + (["--episodes", str(episodes)] if episodes is not None else [])
