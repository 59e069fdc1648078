"""sb3-erp tune: Optuna studies of MultiTaskPPO."""

import signal
import subprocess
import sys
import time

import optuna
import yaml

from sb3_erp.experiments.cli import main
from sb3_erp.experiments.tune import _storage
from tests.test_reliability import tiny_config

optuna.logging.set_verbosity(optuna.logging.WARNING)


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
                "40",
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
    # The trials' budget was 40 episodes; the entry is for a full run: the config's own 66.
    assert best["n_episodes"] == 66 and "The trials ran with n_episodes 40" in text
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
        _tune(config, tmp_path / "s", "--trials", "2", "--jobs", "2"), capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stderr
    more = subprocess.run(
        _tune(config, tmp_path / "s", "--trials", "1", "--seed", "7"), capture_output=True, text=True, timeout=600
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
    again = subprocess.run(_tune(short, tmp_path / "s", "--trials", "1"), capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert "1 trial(s) of a process that is gone marked failed" in again.stdout
    assert [t.state.name for t in _study(tmp_path / "s").trials] == ["FAIL", "COMPLETE"]
