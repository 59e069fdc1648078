"""One training run from a :class:`~sb3_erp.experiments.config.TrainConfig`: what ``sb3-erp train`` does.

A run folder holds::

    config.yml          the config used (every hyperparameter)
    metrics.csv         one row per iteration (see sb3_erp.experiments.metrics)
    best/<task>.zip     the model at each task's best return so far
    best_at_<N>/        best/ as it was when the run reached N episodes (60K, 75K, 80K, 100K)
    checkpoint.ckpt     the latest checkpoint: everything needed to continue exactly
                        (``MultiTaskPPO.load_checkpoint``; earlier versions wrote an SB3
                        archive, checkpoint.zip, which ``--resume`` still reads)
    final_model.zip     the model at the end (normalisation statistics included), written last
    sb3_logs/NN/        SB3's logger output (progress.csv, log.txt), one folder per (re)start
    .lock               while a training writes the folder: its process id and host
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecEnv
from threadpoolctl import threadpool_limits

from sb3_erp.common.checkpoint import atomic_save, read_checkpoint
from sb3_erp.common.multitask.callbacks import StopTrainingOnEpisodes
from sb3_erp.envs import EPISODE_STEPS, REACHER_DOFS, TASK_SEED_STRIDE, make_reacher_tasks, make_task_vec_env, reacher_id
from sb3_erp.experiments.config import (
    MODEL_KEYS,
    ConfigError,
    TrainConfig,
    budget_dependent_keys,
    policy_kwargs,
    read_run_config,
    resolve_goal,
)
from sb3_erp.experiments.metrics import MetricsCallback
from sb3_erp.experiments.run_callbacks import CheckpointEvery, StopOnSignal
from sb3_erp.experiments.run_folder import (
    CHECKPOINT,
    CONFIG,
    FINAL_MODEL,
    LEGACY_CHECKPOINT,
    METRICS,
    RUN_INFO,
    RunFolderError,
    RunLock,
    clear_run,
    describe_run,
    has_checkpoint,
    holds_run,
    is_finished,
)
from sb3_erp.mt_ppo import MTPPO, MultiTaskPPOBase, algorithm_for
from sb3_erp.mt_ppo.success_selection import SuccessProgressCallback
from sb3_erp.mt_ppo.task_selection import (
    ERPCallback,
    RandomTaskCallback,
    RoundRobinTaskCallback,
    TaskSelectionCallback,
    TSCLOnlineCallback,
    TSCLSamplingCallback,
    TSCLWindowCallback,
)

__all__ = ["CHECKPOINT", "FINAL_MODEL", "LEGACY_CHECKPOINT", "has_checkpoint", "is_finished", "make_envs", "train"]

_REACHER_IDS = {reacher_id(d): d for d in REACHER_DOFS}


def make_envs(config: TrainConfig, vectorized: bool = True) -> list[VecEnv]:
    """The tasks' VecEnvs: the padded reachers, or :func:`~sb3_erp.envs.make_task_vec_env` for other ids.

    :param config: the run's config.
    :param vectorized: the reachers as :class:`~sb3_erp.envs.vec_reacher.ReacherVecEnv`, other
        ids as :func:`~sb3_erp.envs.make_task_vec_env` builds them (else SB3's stack of gymnasium
        envs in its ``DummyVecEnv``, as a user without sb3-erp would build them).
    """
    ids = [*config.envs, *config.added_envs]
    if all(env_id in _REACHER_IDS for env_id in ids):
        goal = resolve_goal(config)
        kwargs = dict(n_envs=config.n_envs, env_kwargs=None if goal is None else {"goal": goal}, vectorized=vectorized)
        envs = make_reacher_tasks(seed=config.seed, dofs=[_REACHER_IDS[e] for e in config.envs], **kwargs)  # type: ignore[arg-type]
        # An added task k as if it had been task k of the first call (seed + k * TASK_SEED_STRIDE).
        for k, env_id in enumerate(config.added_envs, start=len(config.envs)):
            envs += make_reacher_tasks(seed=config.seed + k * TASK_SEED_STRIDE, dofs=[_REACHER_IDS[env_id]], **kwargs)  # type: ignore[arg-type]
        return envs
    return [
        make_task_vec_env(
            env_id,
            config.n_envs,
            seed=config.seed + k * TASK_SEED_STRIDE,
            vectorized=vectorized,
            metaworld_fast=config.metaworld_fast,
        )
        for k, env_id in enumerate(ids)
    ]


def make_selector(config: TrainConfig) -> TaskSelectionCallback:
    """The task selection callback of the config."""
    policy = dict(selection=config.selection, temperature=config.temperature, epsilon=config.epsilon)
    if config.task_selection == "random":
        return RandomTaskCallback(window=config.window, returns=config.erp_returns)
    if config.task_selection == "round-robin":
        return RoundRobinTaskCallback(window=config.window, returns=config.erp_returns)
    if config.task_selection == "tscl-online":
        return TSCLOnlineCallback(
            alpha=config.teacher_alpha, returns=config.erp_returns, absolute=config.erp_absolute, **policy
        )
    if config.task_selection == "tscl-window":
        return TSCLWindowCallback(window=config.window, returns=config.erp_returns, absolute=config.erp_absolute, **policy)
    if config.task_selection == "success-progress":
        return SuccessProgressCallback(
            window=config.window,
            rule=config.success_rule,
            floor=config.floor,
            solved_threshold=config.solved_threshold,
            solved_rate=config.solved_rate,
            prioritization=config.prioritization,
            rank_temperature=config.rank_temperature,
            staleness=config.staleness,
        )
    if config.task_selection == "tscl-sampling":
        return TSCLSamplingCallback(
            window=config.window, epsilon=config.epsilon, returns=config.erp_returns, absolute=config.erp_absolute
        )
    return ERPCallback(
        window=config.window,
        selection=config.selection,
        temperature=config.temperature,
        epsilon=config.epsilon,
        returns=config.erp_returns,
        absolute=config.erp_absolute,
    )


#: Config keys of MultiTaskPPO's schedule that MTPPO (every task every iteration) does not take.
NOT_MTPPO_KEYS = ("jumpstart_iterations", "eval_updates_normalization", "eval_rollouts", "eval_every", "batched_evaluation")


def build_model(config: TrainConfig, envs: list[VecEnv], **kwargs: Any) -> MultiTaskPPOBase:
    """The config's algorithm (:func:`~sb3_erp.mt_ppo.algorithm_for` its policy) on ``envs``.

    :param config: the run's config.
    :param envs: one env per task.
    :param kwargs: keyword arguments over the config's.
    """
    algorithm = algorithm_for(config.policy)
    return algorithm(config.policy, envs, **{**model_kwargs(config), **kwargs})


def model_kwargs(config: TrainConfig) -> dict[str, Any]:
    """The keyword arguments of the config's algorithm (schedules parsed the rl-zoo3 way; MTPPO
    gets none of MultiTaskPPO's schedule, which the config checks leave at 0 and the defaults)."""
    hyperparams: dict[str, Any] = {"learning_rate": config.learning_rate, "clip_range": config.clip_range}
    schedules = {key: value for key, value in hyperparams.items() if isinstance(value, str)}
    if schedules:
        # Only schedule strings go through rl-zoo3's parser (numbers are SB3's constants either
        # way): its module imports optuna and matplotlib, 0.8 s of every run's start-up.
        from rl_zoo3.exp_manager import ExperimentManager

        hyperparams.update(ExperimentManager._preprocess_schedules(schedules))
    skip = NOT_MTPPO_KEYS if algorithm_for(config.policy) is MTPPO else ()
    kwargs: dict[str, Any] = {key: getattr(config, key) for key in MODEL_KEYS if key not in skip}
    return {**kwargs, "policy_kwargs": policy_kwargs(config), **hyperparams}


def _user_callbacks(config: TrainConfig) -> list[Any]:
    """The config's ``callback`` entry, built as rl-zoo3 builds it (imported only if there is one)."""
    if not config.callback:
        return []
    from rl_zoo3.utils import get_callback_list

    return get_callback_list({"callback": config.callback})


def save_config(config: TrainConfig, path: Path) -> None:
    """Write ``config`` as the run's ``config.yml`` (atomically: a resume reads it back)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    os.replace(tmp, path)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` where there is none)."""
    import platform

    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def save_run_info(path: Path) -> None:
    """Versions, commit and machine of a run, so its numbers can be traced to the code that made them."""
    import json
    import platform
    import subprocess

    import gymnasium
    import mujoco
    import stable_baselines3

    from sb3_erp.version import __version__

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    info = {
        "sb3_erp": __version__,
        "commit": commit,
        "python": platform.python_version(),
        "torch": th.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "machine": f"{platform.machine()} {platform.processor()} ({os.cpu_count()} cores)",
        # A run repeats bit for bit only on the same kind of CPU (BLAS and libm kernels differ).
        "cpu": cpu_model(),
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }
    path.write_text(json.dumps(info, indent=2))


#: Episode counts at which the best models are kept (Table I's columns; Figure 5 draws at 80K).
SNAPSHOT_EPISODES = (60_000, 75_000, 80_000, 100_000)


def _logger_dir(out: Path) -> Path:
    """A fresh folder for SB3's logs at every (re)start, so a resume never truncates earlier logs."""
    root = out / "sb3_logs"
    root.mkdir(parents=True, exist_ok=True)
    return root / f"{len(list(root.iterdir())):02d}"


def _tensorboard_dir(tensorboard_log: str, out: Path, resume: bool) -> Path:
    """SB3's naming, ``<tensorboard_log>/<name>_<N>``, named after the run folder; a resumed run
    continues in its latest folder, as SB3 does with ``reset_num_timesteps=False``."""
    from stable_baselines3.common.utils import get_latest_run_id

    folder = out.resolve()
    name = f"{folder.parent.name}_{folder.name}"
    latest = get_latest_run_id(tensorboard_log, name)
    return Path(tensorboard_log) / f"{name}_{latest if resume and latest > 0 else latest + 1}"


def _check_extension(saved: TrainConfig, config: TrainConfig, out: Path) -> None:
    """A resumed run may change its budgets (episodes, steps) and add tasks, nothing else (and
    the budgets only where no key depends on them)."""
    old, new = saved.to_dict(), config.to_dict()
    grows = new["added_envs"][: len(old["added_envs"])] == old["added_envs"]
    changed = [
        f"{key} (the run has {old[key]!r})"
        for key in new
        if key not in BUDGETS and old[key] != new[key] and not (key == "added_envs" and grows)
    ]
    if changed:
        raise RunFolderError(f"{out}: resuming cannot change {', '.join(changed)}; start a new run with --out DIR")
    dependent = budget_dependent_keys(saved)
    if any(old[key] != new[key] for key in BUDGETS) and dependent:
        schedules = ", ".join(f"{key}={old[key]!r}" for key in dependent)
        raise RunFolderError(
            f"{out}: cannot change the budget of this run: {schedules} is a schedule over the budget, so its "
            "rows would differ from a run started with the new budget; start a new run with --out DIR and the budget"
        )


def _extend_budgets(config: TrainConfig, saved: TrainConfig, out: Path, episodes: int, timesteps: int) -> None:
    """A resumed run's new budgets, checked against what it has done and saved as its config."""
    if config.n_episodes != saved.n_episodes and (config.n_episodes is None or config.n_episodes < episodes):
        raise RunFolderError(f"{out}: the run has already done {episodes} episodes, more than --episodes {config.n_episodes}")
    if config.n_timesteps != saved.n_timesteps and (config.n_timesteps is None or config.n_timesteps < timesteps):
        raise RunFolderError(
            f"{out}: the run has already taken {timesteps:,} steps, more than --timesteps {config.n_timesteps}"
        )
    if any(getattr(config, key) != getattr(saved, key) for key in BUDGETS):
        save_config(config, out / CONFIG)  # the run's budget is now this one


#: The config keys of a run's budget, which a resume may extend.
BUDGETS = ("n_episodes", "n_timesteps")


def with_a_tasks_share(config: TrainConfig) -> TrainConfig:
    """``config`` with each budget it has grown by one task's share (the budget over its tasks,
    rounded up): what a task added to a finished run gets to train and be evaluated in.

    :param config: the run's config, before the task is added.
    """
    import dataclasses

    n = len(config.envs) + len(config.added_envs)
    grown = {key: -(-getattr(config, key) * (n + 1) // n) for key in BUDGETS if getattr(config, key) is not None}
    return dataclasses.replace(config, **grown)


def _resumed(config: TrainConfig, envs: list[VecEnv], checkpoint: Path, legacy: Path, verbose: int) -> MultiTaskPPOBase:
    """The run's model from its checkpoint, with every task the config lists: the checkpoint may
    be from before the last addition (one just asked for, or a kill in between), so the tasks it
    does not hold yet are added now."""
    if not checkpoint.exists():
        return MultiTaskPPOBase.load(legacy, envs=envs, restore_envs=True, verbose=verbose)
    saved_tasks = len(read_checkpoint(checkpoint)["data"]["task_names"])
    model = MultiTaskPPOBase.load_checkpoint(checkpoint, envs=envs[:saved_tasks], verbose=verbose)
    for env in envs[saved_tasks:]:
        model.add_task(env, alone=config.added_alone, backward_transfer=config.backward_transfer)
    return model


def train(
    config: TrainConfig,
    out: str | Path,
    progress_bar: bool = False,
    verbose: int = 0,
    resume: bool = False,
    overwrite: bool = False,
    callbacks: Sequence[Any] = (),
) -> tuple[MultiTaskPPOBase, int | None]:
    """Train one run into ``out`` (see the module docstring for what it writes).

    The folder is locked while the run writes it (:class:`~sb3_erp.experiments.run_folder.RunLock`).
    A new run into a folder that holds another is refused unless ``overwrite``. With ``resume``,
    training continues from ``out``'s checkpoint exactly as if it had never stopped (same
    ``metrics.csv``); ``config`` is then the run's own, except that ``n_episodes`` and
    ``n_timesteps`` may extend (or shorten, down to what is done) the budget of a finished or
    unfinished run, and ``added_envs`` may grow.

    :param config: the validated config.
    :param out: the run folder (created).
    :param progress_bar: show a progress bar (episodes against the budget).
    :param verbose: 1 to print SB3's logs every iteration.
    :param resume: continue the run in ``out`` (an error if it has no checkpoint).
    :param overwrite: replace a run found in ``out`` (a new run only).
    :param callbacks: more callbacks for ``learn`` (after the run's own).
    :return: the model, and the signal that stopped training early (``None`` if it finished).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with RunLock(out):
        return _train_locked(config, out, progress_bar, verbose, resume, overwrite, list(callbacks))


def _train_locked(
    config: TrainConfig, out: Path, progress_bar: bool, verbose: int, resume: bool, overwrite: bool, extra: list[Any]
) -> tuple[MultiTaskPPOBase, int | None]:
    # Small networks, and runs go one per core: threads only add overhead (numpy's BLAS too: with
    # two runs on two cores its threads contend, matmuls of width-64 modules ran 1.8x slower);
    # ``threads`` gives a run with large products more.
    th.set_num_threads(config.threads)
    threadpool_limits(config.threads)
    checkpoint, legacy = out / CHECKPOINT, out / LEGACY_CHECKPOINT
    if resume:
        if not has_checkpoint(out):
            what = f"holds a run ({describe_run(out)}) but" if holds_run(out) else "has"
            raise RunFolderError(
                f"{out} {what} no checkpoint ({CHECKPOINT}) to resume from: start the run again with --overwrite, "
                "or a new one with --out DIR"
            )
        saved = read_run_config(out / CONFIG)
        _check_extension(saved, config, out)
    elif holds_run(out):
        if not overwrite:
            raise RunFolderError(
                f"{out} already holds a run ({describe_run(out)}): continue it with `sb3-erp train --resume {out}`, "
                "start this one in another folder with --out DIR, or replace it with --overwrite"
            )
        clear_run(out)
    if config.added_envs and not resume:
        raise ConfigError(
            "added_envs grows a run that exists: start it without them, then `sb3-erp train --resume DIR --add-task ID`"
        )
    envs = make_envs(config)
    if resume:
        model = _resumed(config, envs, checkpoint, legacy, verbose)
    else:
        try:
            model = build_model(config, envs, verbose=verbose)
        except (TypeError, ValueError) as exc:
            # Before anything is written: the folder holds no run, so the corrected config can start in it.
            raise ConfigError(f"the model cannot be built from this config: {exc}") from exc
        save_config(config, out / CONFIG)
        save_run_info(out / RUN_INFO)
    done = model.history[-1]["episodes"] if model.history else 0
    if resume and config.added_envs != saved.added_envs:
        save_config(config, out / CONFIG)  # the run's tasks are now these
    if resume:
        _extend_budgets(config, saved, out, done, model.num_timesteps)
    unfinished = (config.n_episodes is None or done < config.n_episodes) and (
        config.n_timesteps is None or model.num_timesteps < config.n_timesteps
    )
    if unfinished:
        (out / FINAL_MODEL).unlink(missing_ok=True)  # an extended run is unfinished until its new end
    logger = configure(str(_logger_dir(out)), ["stdout", "csv", "log"] if verbose else ["csv", "log"])
    if config.tensorboard_log:
        from stable_baselines3.common.logger import TensorBoardOutputFormat

        logger.output_formats.append(TensorBoardOutputFormat(str(_tensorboard_dir(config.tensorboard_log, out, resume))))
    model.set_logger(logger)
    stop = StopOnSignal()
    callbacks = [
        make_selector(config),
        *([StopTrainingOnEpisodes(config.n_episodes)] if config.n_episodes is not None else []),
        MetricsCallback(out / METRICS, best_model_dir=out / "best", snapshot_episodes=SNAPSHOT_EPISODES),
        CheckpointEvery(checkpoint, every=config.checkpoint_every),
        stop,
        *_user_callbacks(config),
        *extra,
    ]
    # Every reacher episode is 50 steps, so there the episode budget is also a step budget; other
    # envs stop on episodes (or n_timesteps). With an episode budget the progress bar counts episodes.
    reachers = all(env_id in _REACHER_IDS for env_id in config.envs)
    budgets = [2**62 if config.n_episodes is None or not reachers else config.n_episodes * EPISODE_STEPS]
    total_timesteps = min(budgets + ([config.n_timesteps] if config.n_timesteps is not None else []))
    if unfinished:
        model.learn(
            total_timesteps - model.num_timesteps,
            callback=callbacks,
            progress_bar=progress_bar,
            reset_num_timesteps=not resume,
        )
    model.save_checkpoint(checkpoint)
    if stop.received is not None:
        return model, stop.received
    atomic_save(model, out / FINAL_MODEL)
    return model, None
