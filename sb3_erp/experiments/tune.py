"""``sb3-erp tune``: Optuna over MultiTaskPPO's hyperparameters, the rl-zoo3 way.

Each trial is an ``sb3-erp train`` run (its folder ``<out>/trials/<number>``) of the method's
config with sampled hyperparameters (:func:`sample_params`, ranges below), budgeted in episodes.
Its objective is the task-mean best return when the budget is reached (``mean/best_return``, the
paper's Table I value); every ``report_every`` iterations it reports that value so far, and the
pruner may stop the trial there. A trial whose budget ends inside the jumpstart is not scored (it
never chose a task): it is recorded as failed, its ``failed_because`` attribute says so. A trial
that raises is recorded as failed and the study goes on;
one whose process was killed stays *running* in the storage until the next ``tune`` on the study
finds its process gone and marks it failed.

The study lives in any Optuna storage (``--storage``: a database URL, or a journal file that
several processes on a shared file system can use); the default is ``<out>/study.journal``. At the
end, ``<out>/best.yml`` holds the best trial's hyperparameters as a config entry that
``sb3-erp train --config <out>/best.yml --method <method>`` trains, ``<out>/trials.csv`` every
trial, and ``<out>/history.png`` Optuna's optimisation-history plot.

Search space (rl-zoo3's PPO sampler where it has the parameter, ``rl_zoo3/hyperparams_opt.py``):

============================  =============================================================
learning_rate                 log-uniform [1e-5, 1e-2]
n_epochs                      1, 5, 10, 20
clip_range                    0.1, 0.2, 0.3, 0.4
ent_coef                      log-uniform [1e-8, 0.1]
batch_size                    16, 32, 64, 128, 256 (those at most one rollout)
module width x depth          [2, 2, 2] (the paper's), [4, 4], [8, 8], [16, 16], [32, 32], [64, 64]
jumpstart_iterations          5, 10, 20, 40 (at least the window)
window                        3, 5, 10
selection                     argmax, softmax (temperature log-uniform [0.01, 1]), epsilon (0.1)
============================  =============================================================
"""

from __future__ import annotations

import csv
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_erp.common.multitask.callbacks import MultiTaskCallback
from sb3_erp.common.multitask.record import IterationRecord
from sb3_erp.experiments.config import ConfigError, TrainConfig, load_config, validate

ARCHITECTURES = {
    "2x3": [2, 2, 2],
    "4x2": [4, 4],
    "8x2": [8, 8],
    "16x2": [16, 16],
    "32x2": [32, 32],
    "64x2": [64, 64],
}
#: The keys a trial samples (the rest of the config is the method's).
TUNED = (
    "learning_rate",
    "n_epochs",
    "clip_range",
    "ent_coef",
    "batch_size",
    "policy_kwargs",
    "jumpstart_iterations",
    "window",
    "selection",
    "temperature",
)


def sample_params(trial: Any, base: TrainConfig) -> dict[str, Any]:
    """A trial's hyperparameters: config keys and values (see the module docstring for the ranges).

    :param trial: the Optuna trial.
    :param base: the method's config (its rollout size bounds the batch size).
    """
    rollout = base.n_steps * base.n_envs
    window = trial.suggest_categorical("window", [3, 5, 10])
    jumpstart = trial.suggest_categorical("jumpstart_iterations", [5, 10, 20, 40])
    selection = trial.suggest_categorical("selection", ["argmax", "softmax", "epsilon"])
    arch = trial.suggest_categorical("net_arch", list(ARCHITECTURES))
    params: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 1e-2, log=True),
        "n_epochs": trial.suggest_categorical("n_epochs", [1, 5, 10, 20]),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3, 0.4]),
        "ent_coef": trial.suggest_float("ent_coef", 1e-8, 0.1, log=True),
        "batch_size": min(trial.suggest_categorical("batch_size", [16, 32, 64, 128, 256]), rollout),
        "policy_kwargs": f"dict(net_arch={ARCHITECTURES[arch]}, activation_fn=nn.Tanh)",
        "jumpstart_iterations": max(jumpstart, window),
        "window": window,
        "selection": selection,
    }
    if selection == "softmax":
        params["temperature"] = trial.suggest_float("temperature", 0.01, 1.0, log=True)
    if base.policy == "SharedMlpPolicy":
        params["jumpstart_iterations"] = 0
    return params


class JumpstartOnly(RuntimeError):
    """A trial whose run never left the jumpstart: its score would not measure the method (Optuna
    records the trial as failed)."""


class _Report(MultiTaskCallback):
    """Reports the task-mean best return so far every ``every`` main-loop iterations (trials of
    other jumpstart lengths are compared in the main loop only); stops a pruned trial."""

    def __init__(self, trial: Any, every: int) -> None:
        super().__init__()
        self.trial = trial
        self.every = every
        self.pruned = False
        self.best: dict[int, float] = {}
        #: Whether the trial's run reached the main loop (a trial that did not is not scored).
        self.reached_main = False

    def _on_iteration_end(self, record: IterationRecord) -> bool:
        for k, value in enumerate(record["return"]):
            if value is not None:
                self.best[k] = max(value, self.best.get(k, -np.inf))
        self.reached_main = self.reached_main or record["phase"] == "main"
        if self.reached_main and record["iteration"] % self.every == 0 and len(self.best) == self.model.n_tasks:
            self.trial.report(self.value(), step=int(record["iteration"]))
            if self.trial.should_prune():
                self.pruned = True
                return False
        return True

    def value(self) -> float:
        """The task-mean of every task's best average return so far."""
        return float(np.mean(list(self.best.values())))


def _storage(url: str | None, out: Path) -> Any:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    if url is None:
        return JournalStorage(JournalFileBackend(str(out / "study.journal")))
    if url.endswith(".journal") or url.endswith(".log"):
        return JournalStorage(JournalFileBackend(url))
    return optuna.storages.RDBStorage(url) if "://" in url else url


def _fail_orphans(study: Any) -> int:
    """Mark as failed the running trials whose process (on this host) is gone; how many."""
    from optuna.trial import TrialState

    from sb3_erp.experiments.run_folder import _alive, _process_start

    failed = 0
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        host, pid, start = trial.user_attrs.get("host"), trial.user_attrs.get("pid"), trial.user_attrs.get("process_start")
        if host != socket.gethostname() or not isinstance(pid, int):
            continue
        if not _alive(pid) or (start is not None and _process_start(pid) not in (None, start)):
            study._storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
            failed += 1
    return failed


def _sampler(name: str, seed: int | None) -> Any:
    import optuna

    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=5)
    raise ConfigError(f"sampler must be tpe or random, got {name!r}")


def _pruner(name: str) -> Any:
    import optuna

    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=0)
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ConfigError(f"pruner must be median or none, got {name!r}")


def tune(
    method: str,
    config: str | Path,
    trials: int,
    out: str | Path,
    episodes: int | None = None,
    jobs: int = 1,
    storage: str | None = None,
    study_name: str | None = None,
    sampler: str = "tpe",
    pruner: str = "median",
    seed: int = 0,
    report_every: int = 20,
) -> Any:
    """Run ``trials`` trials of ``method`` (see the module docstring); return the Optuna study.

    :param method: the config entry to tune.
    :param config: its hyperparameter file.
    :param trials: trials this call runs (``jobs`` processes share them).
    :param out: the study's folder (trial runs, journal, results).
    :param episodes: each trial's episode budget (default: the config's).
    :param jobs: processes running trials at once (each a ``tune`` on the same storage).
    :param storage: an Optuna storage URL or journal file (default ``<out>/study.journal``).
    :param study_name: default ``<method>``.
    :param sampler: ``tpe`` or ``random``.
    :param pruner: ``median`` or ``none``.
    :param seed: the sampler's seed and every trial's training seed.
    :param report_every: iterations between intermediate values (pruning points).
    """
    import optuna

    from sb3_erp.experiments.run import train

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_config(config, method, {"seed": seed, **({"n_episodes": episodes} if episodes else {})})
    # best.yml is for a full run: it keeps the config's own budget, not the trials' shorter one.
    full = load_config(config, method, {"seed": seed})
    budget = {"n_episodes": full.n_episodes, "n_timesteps": full.n_timesteps}
    study_name = study_name or method
    study = optuna.create_study(
        study_name=study_name,
        storage=_storage(storage, out),
        direction="maximize",
        sampler=_sampler(sampler, seed),
        pruner=_pruner(pruner),
        load_if_exists=True,
    )
    orphans = _fail_orphans(study)
    if orphans:
        print(f"tune: {orphans} trial(s) of a process that is gone marked failed")
    workers: list[subprocess.Popen[bytes]] = []
    if jobs > 1:
        share = [trials // jobs + (1 if j < trials % jobs else 0) for j in range(jobs)]
        trials = share[0]
        common = dict(method=method, config=config, out=out, study_name=study_name, sampler=sampler, pruner=pruner)
        common.update(storage=storage or str(out / "study.journal"), episodes=episodes)
        workers = [_worker(trials=n, seed=seed + j, **common) for j, n in enumerate(share[1:], start=1)]

    def objective(trial: Any) -> float:
        from sb3_erp.experiments.run_folder import _process_start

        trial.set_user_attr("host", socket.gethostname())
        trial.set_user_attr("pid", os.getpid())
        trial.set_user_attr("process_start", _process_start(os.getpid()))
        params = sample_params(trial, base)
        trial_config = validate({**base.to_dict(), **params}, where=f"trial {trial.number}")
        report = _Report(trial, report_every)
        train(trial_config, out / "trials" / f"{trial.number:04d}", callbacks=[report])
        if report.pruned:
            raise optuna.TrialPruned()
        if not report.reached_main:
            trial.set_user_attr("failed_because", "the budget ended inside the jumpstart")
            raise JumpstartOnly(
                f"trial {trial.number}: the budget ended inside the jumpstart (jumpstart_iterations "
                f"{trial_config.jumpstart_iterations}), so no task was chosen: not scored"
            )
        for key, value in params.items():
            trial.set_user_attr(key, value)
        return report.value()

    study.optimize(objective, n_trials=trials, catch=(Exception,))
    for worker in workers:
        worker.wait()
    write_results(study, base, method, out, budget)
    return study


def _worker(
    method: str,
    config: str | Path,
    trials: int,
    out: Path,
    study_name: str,
    sampler: str,
    pruner: str,
    seed: int,
    storage: str,
    episodes: int | None,
) -> subprocess.Popen[bytes]:
    """A ``tune`` process running ``trials`` more trials of the same study (``--jobs``' others)."""
    cmd = [sys.executable, "-m", "sb3_erp.experiments.cli", "tune", "--method", method, "--config", str(config)]
    cmd += ["--trials", str(trials), "--out", str(out), "--study-name", study_name, "--sampler", sampler]
    cmd += ["--pruner", pruner, "--seed", str(seed), "--jobs", "1", "--storage", storage]
    cmd += ["--episodes", str(episodes)] if episodes else []
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL)


def write_results(study: Any, base: TrainConfig, method: str, out: Path, budget: dict[str, int | None] | None = None) -> None:
    """``best.yml`` (the best trial as a config entry), ``trials.csv`` and ``history.png``.

    :param study: the Optuna study.
    :param base: the config the trials started from (their budget included).
    :param method: the config entry tuned.
    :param out: the study's folder.
    :param budget: ``n_episodes`` and ``n_timesteps`` for ``best.yml`` (the run it is meant for);
        default the trials' own.
    """
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    with open(out / "trials.csv", "w", newline="") as f:
        names = sorted({k for t in trials for k in t.params})
        writer = csv.writer(f)
        writer.writerow(["number", "state", "value", *names])
        for t in trials:
            writer.writerow([t.number, t.state.name, t.value, *(t.params.get(k) for k in names)])
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    if complete:
        best = max(complete, key=lambda t: t.value)
        entry = {**base.to_dict(), **{k: best.user_attrs[k] for k in TUNED if k in best.user_attrs}, **(budget or {})}
        trial_budget = ", ".join(f"{k} {base.to_dict()[k]}" for k in ("n_episodes", "n_timesteps") if base.to_dict()[k])
        run_budget = ", ".join(f"{k} {entry[k]}" for k in ("n_episodes", "n_timesteps") if entry[k])
        header = (
            f"# sb3-erp tune: the best of {len(complete)} complete trials of study {study.study_name!r}: "
            f"trial {best.number}, task-mean best return {best.value:.4f}\n"
            f"# The trials ran with {trial_budget}; this entry has the budget of the config tuned ({run_budget}).\n"
        )
        (out / "best.yml").write_text(header + yaml.safe_dump({method: entry}, sort_keys=False))
        import matplotlib

        matplotlib.use("Agg")
        from optuna.visualization.matplotlib import plot_optimization_history

        ax = plot_optimization_history(study)
        ax.figure.savefig(out / "history.png", dpi=100, bbox_inches="tight")
