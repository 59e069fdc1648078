"""``sb3-erp reproduce``: every method x seed as a separate ``sb3-erp train`` process, resumable.

A finished run (``final_model.zip`` present) is skipped; an unfinished one with a checkpoint
continues from it (``train --resume``); any other starts afresh, under ``train``'s rules for run
folders (a folder holding another run is refused, a locked one is reported as failed). Each run's output goes to
``<out>/<method>/seed<k>/train.log``. Interrupting ``reproduce`` passes the signal on: the runs
save a checkpoint and stop, and the next ``reproduce`` continues them.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from sb3_erp.experiments.config import load_config
from sb3_erp.experiments.run_folder import is_finished, run_command


def recorded_finished(records: Path | None, method: str, seed: int) -> bool:
    """Whether ``records`` (a folder of committed run records, ``<method>/seed<k>/STATUS``, as
    ``docs/results/collect.sh`` writes them) holds a finished run of ``method`` and ``seed``."""
    if records is None:
        return False
    status = records / method / f"seed{seed}" / "STATUS"
    return status.is_file() and status.read_text().strip() == "finished"


def reproduce(
    methods: Sequence[str],
    seeds: Iterable[int],
    out: Path,
    jobs: int = 2,
    config: str = "",
    episodes: int | None = None,
    records: Path | None = None,
    backend: str = "local",
    address: str | None = None,
    cpus_per_run: float = 1.0,
) -> list[str]:
    """Run every method x seed, ``jobs`` at a time (or as Ray tasks); return the runs that failed.

    :param methods: entries of the config.
    :param seeds: seeds.
    :param out: root folder.
    :param jobs: concurrent processes.
    :param config: the hyperparameter file.
    :param episodes: episode budget of runs that start now.
    :param records: committed records of finished runs to skip too (a sweep resumed on another
        machine, where only the records are).
    :param backend: ``local`` (``jobs`` processes here) or ``ray`` (a Ray task per run, see
        :mod:`sb3_erp.experiments.ray_backend`; ``jobs`` then sizes the local Ray instance).
    :param address: with ``ray``, a running cluster's address (default: start a local instance).
    :param cpus_per_run: with ``ray``, CPUs reserved per run.
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if backend == "ray":
        from sb3_erp.experiments.ray_backend import require_ray

        require_ray()  # before anything runs: say what to install
    for method in methods:  # fail fast on a typo, before starting anything
        load_config(config, method)
    # Seed-major, so that a partial protocol has the same seeds for every method.
    runs = [(m, s, out / m / f"seed{s}") for s in seeds for m in methods]
    todo = [r for r in runs if not is_finished(r[2]) and not recorded_finished(records, r[0], r[1])]
    if backend == "ray":
        from sb3_erp.experiments.ray_backend import reproduce_on_ray

        print(f"reproduce: {len(runs) - len(todo)} of {len(runs)} runs already finished, {len(todo)} to run")
        # Without an address the local instance gets ``jobs`` CPUs, as many runs at a time as --jobs.
        return reproduce_on_ray(todo, config, episodes, address, cpus_per_run, None if address else jobs)
    print(f"reproduce: {len(runs) - len(todo)} of {len(runs)} runs already finished, {len(todo)} to run, {jobs} at a time")

    def run(item: tuple[str, int, Path]) -> tuple[str, int]:
        method, seed, run_dir = item
        run_dir.mkdir(parents=True, exist_ok=True)
        cmd = run_command(method, seed, run_dir, config, episodes)
        start = time.time()
        with open(run_dir / "train.log", "a") as log:
            code = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
        print(
            f"reproduce: {method} seed {seed}: {'done' if code == 0 else f'exit {code}'} in {time.time() - start:.0f} s",
            flush=True,
        )
        return f"{method}/seed{seed}", code

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        results = list(pool.map(run, todo))
    return [name for name, code in results if code != 0]
