"""``sb3-erp reproduce --backend ray``: every run of a sweep as a Ray task, on one machine or a cluster.

Each method x seed is one Ray task (one CPU by default) that runs the same ``sb3-erp train``
command as the local backend, in a child process writing ``<out>/<method>/seed<k>/train.log``.
The run folders live under one ``--out`` that every node sees (a shared file system: NFS, a
cluster volume...), so a finished run is skipped and an unfinished one resumed exactly as by
``--jobs``, whichever node picks it up.

Failures: the child dies with the Ray worker that runs it (``PR_SET_PDEATHSIG``), and a child
killed by a signal fails the task, so a worker, a node or a training process that dies mid-run
makes Ray retry the task (``max_retries``); the retry builds its command afresh, finds the run's
checkpoint and resumes, losing at most the iteration in progress. A run that exits with an error
of its own (a bad config, a folder holding another run) is not retried: it is reported failed.
"""

from __future__ import annotations

import ctypes
import signal
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_erp.experiments.errors import MissingExtraError
from sb3_erp.experiments.run_folder import LOCK, run_command

#: Attempts after the first when a run's worker or training process dies.
MAX_RETRIES = 3


class RunKilled(RuntimeError):
    """A training process ended by a signal (killed, or its node lost): Ray retries the task."""


def require_ray() -> Any:
    """The ``ray`` module, or :class:`MissingExtraError` saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise MissingExtraError('--backend ray needs Ray: pip install "sb3-erp[ray]" (or pip install "ray>=2.9")') from exc
    return ray


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    # Linux: the training gets SIGKILL when the Ray worker running it dies, so a retried task
    # never races an orphaned training for the run folder.
    PR_SET_PDEATHSIG = 1
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass


def run_task(method: str, seed: int, run_dir: str, config: str, episodes: int | None) -> int:
    """One run, in a child process; its exit code. Raises :class:`RunKilled` if a signal ended it.

    :param method: config entry.
    :param seed: seed.
    :param run_dir: the run folder (on the shared file system).
    :param config: hyperparameter file (a path every node can read).
    :param episodes: episode budget of a run that starts now.
    """
    folder = Path(run_dir)
    folder.mkdir(parents=True, exist_ok=True)
    cmd = run_command(method, seed, folder, config, episodes)  # at every attempt: resumes after a crash
    with open(folder / "train.log", "a") as log:
        resuming = "--resume" in cmd
        log.write(f"reproduce (ray, {'resuming from the checkpoint' if resuming else 'starting'}): {' '.join(cmd)}\n")
        log.flush()
        code = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, preexec_fn=_die_with_parent)
    if code < 0:
        raise RunKilled(f"{method} seed {seed}: training ended by signal {-code}")
    return code


def reproduce_on_ray(
    runs: Sequence[tuple[str, int, Path]],
    config: str,
    episodes: int | None,
    address: str | None = None,
    cpus_per_run: float = 1.0,
    num_cpus: int | None = None,
    max_retries: int = MAX_RETRIES,
    poll_seconds: float = 10.0,
) -> list[str]:
    """Run ``runs`` as Ray tasks and print the sweep's progress; return the runs that failed.

    :param runs: (method, seed, run folder) of every run to do.
    :param config: hyperparameter file.
    :param episodes: episode budget of runs that start now.
    :param address: a running cluster's address (``ray start --head`` prints it; ``auto`` finds
        the local one); ``None`` starts a local Ray instance for this sweep.
    :param cpus_per_run: CPUs Ray reserves per run.
    :param num_cpus: CPUs of the local instance (``None``: all); ignored with ``address``.
    :param max_retries: attempts after the first when a worker, node or training dies.
    :param poll_seconds: longest wait between progress lines.
    """
    ray = require_ray()
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address is not None:
            kwargs["address"] = address
        elif num_cpus is not None:
            kwargs["num_cpus"] = num_cpus
        ray.init(**kwargs)
    try:
        task = ray.remote(run_task).options(num_cpus=cpus_per_run, max_retries=max_retries, retry_exceptions=[RunKilled])
        pending = {
            task.remote(method, seed, str(run_dir), config, episodes): (method, seed, run_dir)
            for method, seed, run_dir in runs
        }
        failed: list[str] = []
        done = 0
        last: tuple[int, ...] = ()
        start = time.time()
        print(f"reproduce: {len(pending)} runs on Ray ({ray.cluster_resources().get('CPU', 0):.0f} CPUs)", flush=True)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=poll_seconds)
            for ref in ready:
                method, seed, _ = pending.pop(ref)
                try:
                    code = ray.get(ref)
                except Exception as exc:  # retries exhausted, or the task could not run
                    code, why = None, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                else:
                    why = f"exit {code}"
                if code == 0:
                    done += 1
                else:
                    failed.append(f"{method}/seed{seed}")
                print(f"reproduce: {method} seed {seed}: {'done' if code == 0 else why}", flush=True)
            # A run is running while its training holds the folder's lock (on the shared file system).
            running = sum((run_dir / LOCK).exists() for _, _, run_dir in pending.values())
            status = (done, running, len(failed), len(pending) - running)
            if status != last:
                print(
                    f"reproduce: {done} done, {running} running, {len(failed)} failed, {len(pending) - running} waiting "
                    f"({time.time() - start:.0f} s)",
                    flush=True,
                )
                last = status
        return failed
    finally:
        if started_here:
            ray.shutdown()
