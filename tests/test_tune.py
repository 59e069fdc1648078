"""sb3-erp tune: Optuna studies of MultiTaskPPO."""

import signal
import subprocess
import sys
import time

import optuna
import pytest
import yaml

from sb3_erp.experiments.cli import main
from sb3_erp.experiments.tune import _storage
from tests.test_reliability import tiny_config

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness

optuna.logging.set_verbosity(optuna.logging.WARNING)
#: A budget past the longest jumpstart a trial samples (40 iterations x 3 tasks x 2 episodes):
#: a trial that ends inside its jumpstart is not scored.
PAST_JUMPSTART = ("--episodes", "250")


def _tune(config, out, *extra):
    return [
        sys.executable,
        "-m",
        "sb3_erp.experiments.cli",
        "tune",
        "--method",
        "erp-bpnn",
        "--config",
        str(config),
        "--out",
        str(out),
        *extra,
    ]


def _study(out, name="erp-bpnn"):
    return optuna.load_study(study_name=name, storage=_storage(None, out))


def test_two_trials_write_a_config_entry_that_trains(tmp_path):
    config = tiny_config(tmp_path)
    assert (
        main(
            [
                "tune",
                "--method",
                "erp-bpnn",
                "--config",
                str(config),
                "--trials",
                "2",
                "--out",
                str(tmp_path / "s"),
                "--report-every",
                "5",
                "--episodes",
                "250",  # past the longest jumpstart sampled (40 iterations x 3 tasks x 2 episodes)
            ]
        )
        == 0
    )
    study = _study(tmp_path / "s")
    assert [t.state.name for t in study.trials] == ["COMPLETE", "COMPLETE"]
    for name in ("best.yml", "trials.csv", "history.png"):
        assert (tmp_path / "s" / name).is_file(), name
    text = (tmp_path / "s" / "best.yml").read_text()
    best = yaml.safe_load(text)["erp-bpnn"]
    assert best["learning_rate"] == study.best_trial.params["learning_rate"]
    # The trials' budget was 250 episodes; the entry is for a full run: the config's own 66.
    assert best["n_episodes"] == 66 and "The trials ran with n_episodes 250" in text
    assert (
        main(
            [
                "train",
                "--config",
                str(tmp_path / "s" / "best.yml"),
                "--method",
                "erp-bpnn",
                "--out",
                str(tmp_path / "t"),
                "--no-progress",
            ]
        )
        == 0
    )
    assert (tmp_path / "t" / "final_model.zip").is_file()


def test_two_processes_add_trials_to_one_study(tmp_path):
    config = tiny_config(tmp_path)
    result = subprocess.run(
        _tune(config, tmp_path / "s", "--trials", "2", "--jobs", "2", *PAST_JUMPSTART),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    more = subprocess.run(
        _tune(config, tmp_path / "s", "--trials", "1", "--seed", "7", *PAST_JUMPSTART),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert more.returncode == 0, more.stderr
    trials = _study(tmp_path / "s").trials
    assert len(trials) == 3 and all(t.state.name == "COMPLETE" for t in trials)
    assert len({t.user_attrs["pid"] for t in trials}) == 3  # three processes, one study


def test_a_killed_trial_leaves_the_study_usable(tmp_path):
    config = tiny_config(tmp_path, n_episodes=5000)
    proc = subprocess.Popen(_tune(config, tmp_path / "s", "--trials", "1"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    metrics = tmp_path / "s" / "trials" / "0000" / "metrics.csv"
    start = time.time()
    while not (metrics.is_file() and len(metrics.read_text().splitlines()) > 3):
        assert proc.poll() is None and time.time() - start < 120, proc.stderr.read()
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert [t.state.name for t in _study(tmp_path / "s").trials] == ["RUNNING"]
    short = tiny_config(tmp_path)
    again = subprocess.run(
        _tune(short, tmp_path / "s", "--trials", "1", *PAST_JUMPSTART), capture_output=True, text=True, timeout=600
    )
    assert again.returncode == 0, again.stderr
    assert "1 trial(s) of a process that is gone marked failed" in again.stdout
    assert [t.state.name for t in _study(tmp_path / "s").trials] == ["FAIL", "COMPLETE"]


def test_a_trial_that_ends_inside_the_jumpstart_is_not_scored(tmp_path, monkeypatch):
    """Its score would be the jumpstart's, no task ever chosen: the trial fails, saying why."""
    from sb3_erp.experiments import tune as tune_module

    sampled = tune_module.sample_params
    lengths = iter([40, 5])

    def forced(trial, base):
        return {**sampled(trial, base), "jumpstart_iterations": next(lengths), "window": 3}

    monkeypatch.setattr(tune_module, "sample_params", forced)
    config = tiny_config(tmp_path)
    out = tmp_path / "s"
    tune_module.tune("erp-bpnn", config, trials=2, out=out, episodes=40, pruner="none", report_every=5)
    jumpstart_only, scored = _study(out).trials
    assert jumpstart_only.state.name == "FAIL"
    assert jumpstart_only.user_attrs["failed_because"] == "the budget ended inside the jumpstart"
    assert scored.state.name == "COMPLETE" and scored.value is not None
