"""Run folders: resume that never surprises, one run per folder, locks, TensorBoard."""

import json
import os
import re
import subprocess
import sys
import time

import pytest
import yaml

from sb3_erp.experiments.cli import main
from sb3_erp.experiments.metrics import read_metrics
from sb3_erp.experiments.run_folder import LOCK, RunFolderError, RunLock, run_command
from tests.test_reliability import _wait_for_rows, tiny_config, train_cmd

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness


def _train(config, out, *extra, method="erp-bpnn", seed=0):
    return main(
        ["train", "--method", method, "--config", str(config), "--out", str(out), "--seed", str(seed), "--no-progress", *extra]
    )


def _resume(out, *extra):
    return main(["train", "--resume", str(out), "--no-progress", *extra])


def _files(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished tiny run (66 episodes), and the same config run straight to 120 episodes."""
    root = tmp_path_factory.mktemp("runs")
    config = tiny_config(root)
    assert _train(config, root / "run") == 0
    assert _train(config, root / "straight120", "--episodes", "120") == 0
    return config, root


def test_resume_extends_a_finished_run_to_the_rows_of_a_longer_run(finished, tmp_path, capsys):
    import shutil

    config, root = finished
    run = tmp_path / "run"
    shutil.copytree(root / "run", run)
    assert _resume(run, "--episodes", "120") == 0
    assert (run / "metrics.csv").read_bytes() == (root / "straight120" / "metrics.csv").read_bytes()
    assert yaml.safe_load((run / "config.yml").read_text())["n_episodes"] == 120
    assert (run / "final_model.zip").is_file()
    # The same flags as the run's own are no change; a budget below what is done is refused.
    assert _resume(run, "--seed", "0", "--method", "erp-bpnn", "--config", str(config)) == 0
    assert _resume(run, "--episodes", "30") == 2
    assert "already done" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--seed", "1"], "--seed 1 with --resume: the run in .* has seed 0"),
        (["--method", "random-mlp"], "differs in policy, task_selection"),
        (["--overwrite"], "use one of them"),
        (["--out", "elsewhere"], "cannot move it"),
    ],
)
def test_resume_refuses_flags_that_would_change_the_run(finished, flags, message, capsys):
    config, root = finished
    before = _files(root / "run")
    extra = [*flags, "--config", str(config)] if "--method" in flags else flags
    assert _resume(root / "run", *extra) == 2
    assert re.search(message, capsys.readouterr().err)
    assert _files(root / "run") == before


def test_budget_cannot_change_under_a_schedule_over_the_budget(tmp_path, capsys):
    config = tiny_config(tmp_path, learning_rate="lin_0.0003")
    assert _train(config, tmp_path / "run") == 0
    before = _files(tmp_path / "run")
    assert _resume(tmp_path / "run", "--episodes", "120") == 2
    assert "learning_rate='lin_0.0003' is a schedule over the budget" in capsys.readouterr().err
    assert _files(tmp_path / "run") == before


def test_metrics_without_a_checkpoint_is_an_error_not_a_restart(finished, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(finished[1] / "run", run)
    (run / "checkpoint.ckpt").unlink()
    before = _files(run)
    assert _resume(run) == 2
    err = capsys.readouterr().err
    assert "holds a run" in err and "no checkpoint (checkpoint.ckpt) to resume from" in err and "--overwrite" in err
    assert _files(run) == before


def test_unreadable_config_names_the_file_and_line(finished, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(finished[1] / "run", run)
    lines = (run / "config.yml").read_text().splitlines()
    lines[3] = "n_envs: [2"
    (run / "config.yml").write_text("\n".join(lines) + "\n")
    assert _resume(run) == 2
    err = capsys.readouterr().err
    assert f"{run / 'config.yml'}, line " in err and "not valid YAML" in err


def test_a_new_run_into_a_folder_holding_one_is_refused(finished, tmp_path, capsys):
    import shutil

    config, root = finished
    run = tmp_path / "run"
    shutil.copytree(root / "run", run)
    before = _files(run)
    assert _train(config, run, method="random-mlp", seed=1) == 2
    err = capsys.readouterr().err
    assert f"{run} already holds a run (BPNNPolicy with erp task selection, seed 0" in err
    assert "--resume" in err and "--out DIR" in err and "--overwrite" in err
    assert _files(run) == before
    # --overwrite replaces it, leaving files that are not the run's alone.
    (run / "notes.txt").write_text("mine")
    assert _train(config, run, "--overwrite", method="random-mlp", seed=1) == 0
    saved = yaml.safe_load((run / "config.yml").read_text())
    assert saved["seed"] == 1 and saved["policy"] == "IndependentMlpPolicy"
    assert (run / "notes.txt").read_text() == "mine"
    assert len(list((run / "sb3_logs").iterdir())) == 1


def test_a_second_training_into_a_locked_folder_is_refused(finished, tmp_path):
    config, _ = finished
    out = tmp_path / "run"
    first = subprocess.Popen(
        [*train_cmd(config, out), "--episodes", "400"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    _wait_for_rows(out / "metrics.csv", 3, first)
    holder = json.loads((out / LOCK).read_text())
    assert holder["pid"] == first.pid
    second = subprocess.run(train_cmd(config, out, method="random-mlp", seed=3), capture_output=True, text=True, timeout=300)
    assert second.returncode == 2
    assert f"is in use by process {first.pid} on host" in second.stderr
    assert first.poll() is None, "the first training should still be running"
    assert first.wait(timeout=300) == 0, first.stderr.read()
    # The first run's files are its own alone: its config, one row per iteration, and no lock left.
    rows = read_metrics(out / "metrics.csv")
    assert [r["iteration"] for r in rows] == list(range(1, len(rows) + 1)) and rows[-1]["episodes"] >= 400
    saved = yaml.safe_load((out / "config.yml").read_text())
    assert saved["seed"] == 0 and saved["policy"] == "BPNNPolicy" and saved["n_episodes"] == 400
    assert not (out / LOCK).exists()


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path):
    import socket

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    assert not RunLock(tmp_path).in_use()  # no lock
    (tmp_path / LOCK).write_text(json.dumps({"pid": gone.pid, "host": socket.gethostname(), "since": time.time()}))
    assert not RunLock(tmp_path).in_use()  # a stale one: a sweep may take the run
    with RunLock(tmp_path) as lock:
        assert json.loads((tmp_path / LOCK).read_text())["pid"] == os.getpid() and lock.held
        assert not RunLock(tmp_path).in_use()  # this process's own
    assert not (tmp_path / LOCK).exists()
    # A live holder, or one on another host, keeps it.
    (tmp_path / LOCK).write_text(json.dumps({"pid": os.getppid(), "host": socket.gethostname(), "since": 0}))
    assert RunLock(tmp_path).in_use()
    with pytest.raises(RunFolderError, match=f"in use by process {os.getppid()}"):
        RunLock(tmp_path).acquire()
    (tmp_path / LOCK).write_text(json.dumps({"pid": 1, "host": "elsewhere", "since": 0}))
    assert RunLock(tmp_path).in_use()
    with pytest.raises(RunFolderError, match=r"on host elsewhere.*if that process is gone, delete"):
        RunLock(tmp_path).acquire()
    (tmp_path / LOCK).write_text("{not json")
    assert RunLock(tmp_path).in_use()  # unreadable: not taken over


def test_reproduce_follows_the_run_folder_rules(finished, tmp_path):
    import shutil

    config, root = finished
    run = tmp_path / "erp-bpnn" / "seed0"
    shutil.copytree(root / "run", run)
    resume = run_command("erp-bpnn", 0, run, str(config), None)
    assert "--resume" in resume and "--seed" in resume  # states what the run should be
    # A folder whose run never wrote a row is started again; one with rows and no checkpoint is not.
    empty = tmp_path / "random-mlp" / "seed0"
    empty.mkdir(parents=True)
    (empty / "config.yml").write_text((run / "config.yml").read_text())
    assert "--overwrite" in run_command("random-mlp", 0, empty, str(config), None)
    (run / "checkpoint.ckpt").unlink()
    assert "--overwrite" not in run_command("erp-bpnn", 0, run, str(config), None)
    # Resuming under another seed (a folder of another run) is refused.
    shutil.copytree(root / "run", tmp_path / "x")
    result = subprocess.run(run_command("erp-bpnn", 1, tmp_path / "x", str(config), None), capture_output=True, text=True)
    assert result.returncode == 2 and "has seed 0" in result.stderr


def test_tensorboard_log_writes_per_task_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    config = tiny_config(tmp_path, tensorboard_log=str(tmp_path / "tb"))
    assert _train(config, tmp_path / "erp" / "seed0") == 0
    folders = list((tmp_path / "tb").iterdir())
    assert [f.name for f in folders] == ["erp_seed0_1"]
    events = EventAccumulator(str(folders[0]))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    for name in ("Reacher2DoF-v0", "Reacher3DoF-v0", "Reacher4DoF-v0"):
        assert f"task/{name}/return" in tags and f"task/{name}/distance" in tags
    assert len(events.Scalars("task/Reacher2DoF-v0/return")) >= 5
    assert _resume(tmp_path / "erp" / "seed0", "--episodes", "80") == 0
    assert [f.name for f in (tmp_path / "tb").iterdir()] == ["erp_seed0_1"]  # a resume continues its folder
