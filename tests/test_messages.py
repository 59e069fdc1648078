"""What a new user runs into, each with a clear error or warning naming the task, key or file."""

import errno
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from gymnasium.error import DependencyNotInstalled
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_erp import ERPCallback, MultiTaskPPO, StopTrainingOnEpisodes, TaskEvalCallback
from sb3_erp.common.checkpoint import DiskFullError, write_checkpoint
from sb3_erp.common.multitask.callbacks import TimestepProgressBarCallback
from sb3_erp.envs import make_reacher_tasks
from sb3_erp.experiments.cli import main
from sb3_erp.experiments.metrics import read_metrics
from sb3_erp.experiments.report import ReportError, report
from sb3_erp.experiments.run_folder import CONFIG, holds_run

SMALL = dict(n_steps=50, batch_size=50, n_epochs=1, policy_kwargs=dict(net_arch=[8, 8]))
# CartPole + Acrobot at toy scale: 2 envs x 32 steps an iteration, jumpstart of 5 (the ERP window).
CLASSIC = dict(
    envs=["CartPole-v1", "Acrobot-v1"],
    n_envs=2,
    n_steps=32,
    batch_size=32,
    n_epochs=1,
    jumpstart_iterations=5,
    policy_kwargs="dict(net_arch=[8, 8])",
)


def _write_config(tmp_path, **entry):
    path = tmp_path / "config.yml"
    path.write_text(yaml.safe_dump({"erp-bpnn": {**CLASSIC, **entry}}))
    return path


def _train(config, out, *extra):
    return main(["train", "--config", str(config), "--out", str(out), "--no-progress", *extra])


# --- item 3: a budget shorter than the jumpstart ----------------------------------------------


def test_step_budget_shorter_than_the_jumpstart_warns_naming_the_untrained_tasks():
    model = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), jumpstart_iterations=3, **SMALL)
    with pytest.warns(UserWarning, match=r"needs 900: .*Reacher3DoF-v0, Reacher4DoF-v0 will not train at all"):
        model.learn(250, callback=ERPCallback())
    assert {r["task"] for r in model.history} == {0}


def test_episode_budget_inside_the_jumpstart_warns_naming_the_untrained_tasks():
    model = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), jumpstart_iterations=3, **SMALL)
    with pytest.warns(
        UserWarning, match=r"episode budget inside the jumpstart .*Reacher3DoF-v0, Reacher4DoF-v0 never trained"
    ):
        model.learn(10**9, callback=[ERPCallback(), StopTrainingOnEpisodes(4)])


# --- item 5: a NaN observation names its task -------------------------------------------------


def test_nan_observation_names_the_task():
    import gymnasium as gym

    class NanObservation(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (16,), dtype=np.float32)
        action_space = gym.spaces.Box(-1, 1, (2,), dtype=np.float32)

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(16, np.float32), {}

        def step(self, action):
            return np.full(16, np.nan, np.float32), 0.0, False, False, {}

    model = MultiTaskPPO(
        "BPNNPolicy",
        [make_reacher_tasks(n_envs=2)[0], DummyVecEnv([NanObservation] * 2)],
        task_names=["arm", "broken"],
        jumpstart_iterations=1,
        **SMALL,
    )
    with pytest.raises(ValueError, match=r"^task 'broken': found nan in observations"):
        model.learn(10_000)


# --- item 6: a config that fails while the model is built ---------------------------------------


def test_unknown_policy_kwargs_key_is_a_config_error(tmp_path, capsys):
    config = _write_config(tmp_path, policy_kwargs="dict(net_arh=[8, 8])", n_timesteps=640)
    assert _train(config, tmp_path / "run") == 2
    assert "policy_kwargs: BPNNPolicy has no argument 'net_arh' (did you mean 'net_arch'?)" in capsys.readouterr().err
    assert not holds_run(tmp_path / "run")


def test_failed_build_leaves_no_run_and_the_fixed_config_starts(tmp_path, capsys):
    out = tmp_path / "run"
    bad = _write_config(tmp_path, policy_kwargs="dict(net_arch=[8, 8], lateral_rank=0)", n_timesteps=640)
    assert _train(bad, out) == 2
    assert "the model cannot be built from this config" in capsys.readouterr().err
    assert not holds_run(out)
    good = _write_config(tmp_path, n_timesteps=640)
    assert _train(good, out) == 0
    assert (out / "final_model.zip").is_file()


# --- item 7: n_timesteps alone is the budget ----------------------------------------------------


def test_n_timesteps_alone_is_the_budget_and_non_reacher_metrics_have_no_reacher_columns(tmp_path, capsys):
    out = tmp_path / "run"
    assert _train(_write_config(tmp_path, n_timesteps=640), out) == 0
    saved = yaml.safe_load((out / CONFIG).read_text())
    assert saved["n_episodes"] is None and saved["n_timesteps"] == 640
    rows = read_metrics(out / "metrics.csv")
    assert rows[-1]["timesteps"] == 640 and len(rows) == 10  # the jumpstart, 64 steps an iteration
    header = (out / "metrics.csv").read_text().splitlines()[0]
    assert "CartPole-v1/return" in header and "distance" not in header and "path_deviation" not in header
    # --- item 10: resuming a finished run says so
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert "has already finished" in capsys.readouterr().out


def test_a_config_without_a_budget_is_refused(tmp_path, capsys):
    assert _train(_write_config(tmp_path), tmp_path / "run") == 2
    assert "n_episodes or n_timesteps must be set" in capsys.readouterr().err


# --- item 8: recording needs pygame for CartPole --------------------------------------------------


def test_rendering_without_its_package_names_the_extra():
    from sb3_erp.experiments.errors import MissingExtraError
    from sb3_erp.experiments.video import play

    class NoPygame:
        def reset(self):
            return np.zeros((1, 4))

        def render(self):
            raise DependencyNotInstalled("pygame is not installed, run `pip install gymnasium[classic-control]`")

    class View:
        task_name = "CartPole-v1"

    with pytest.raises(MissingExtraError, match=r"rendering task CartPole-v1 .*sb3-erp\[render\]"):
        play(View(), NoPygame(), 1)


def test_a_classic_control_run_records(tmp_path):
    from sb3_erp.experiments.video import record

    out = tmp_path / "run"
    assert _train(_write_config(tmp_path, n_timesteps=640), out) == 0
    files = record(out, episodes=1, fmt="gif")
    assert sorted(f.name for f in files) == ["Acrobot-v1_final.gif", "CartPole-v1_final.gif"]
    assert all(f.stat().st_size > 1000 for f in files)


# --- item 9: report on short runs and on other layouts --------------------------------------------


def test_report_says_why_table_cells_are_empty(tmp_path):
    out = tmp_path / "runs" / "erp-bpnn" / "seed0"
    model = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), jumpstart_iterations=1, **SMALL)
    from sb3_erp.experiments.metrics import MetricsCallback

    model.learn(900, callback=[ERPCallback(), MetricsCallback(out / "metrics.csv")])
    with pytest.warns(UserWarning, match=r"longest run has 1[0-9]: every cell is n/a"):
        report(tmp_path / "runs", tmp_path / "report")


def test_report_on_another_layout_says_what_it_expects(tmp_path):
    run = tmp_path / "runs" / "erp-bpnn" / "seed0"
    run.mkdir(parents=True)
    (run / "metrics.csv").write_text("iteration\n")
    with pytest.raises(ReportError, match="is one run; report reads a folder of runs laid out as <method>/seed<k>/"):
        report(run)
    with pytest.raises(ReportError, match="holds the seeds of one method; give the folder above it"):
        report(run.parent)
    with pytest.raises(ReportError, match="no runs under"):
        report(tmp_path / "elsewhere")
    assert main(["report", str(run)]) == 2


# --- item 10: noise ---------------------------------------------------------------------------


def test_task_eval_callback_on_a_batched_env_does_not_warn(recwarn):
    model = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), jumpstart_iterations=1, **SMALL)
    evaluate = TaskEvalCallback(make_reacher_tasks(n_envs=1, seed=5, dofs=(3,))[0], task="Reacher3DoF-v0", eval_freq=50)
    model.learn(300, callback=[ERPCallback(), evaluate])
    assert not [w for w in recwarn if "not of the same type" in str(w.message)]
    assert np.isfinite(evaluate.last_mean_reward)  # it evaluated


def test_progress_bar_stops_at_its_budget():
    model = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), jumpstart_iterations=1, **SMALL)
    bar = TimestepProgressBarCallback(250)
    model.learn(250, callback=[ERPCallback(), bar])
    assert model.num_timesteps == 300 and bar.pbar.n == bar.pbar.total == 250  # the last iteration passes 250


# --- item 11: a full disk -----------------------------------------------------------------------


def test_full_disk_keeps_the_previous_checkpoint_and_no_temporary_file(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.ckpt"
    write_checkpoint(path, {"a": 1})
    before = path.read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(DiskFullError, match=r"no space left to write .*checkpoint.ckpt \(the previous one is intact\)"):
        write_checkpoint(path, {"a": 2})
    assert path.read_bytes() == before
    assert [p.name for p in Path(tmp_path).iterdir()] == ["checkpoint.ckpt"]


def test_full_disk_mid_run_says_how_to_continue(tmp_path, monkeypatch, capsys):
    import sb3_erp.common.checkpoint as checkpoint

    calls = {"n": 0}
    real = checkpoint.os.fsync

    def fill_after_three(fd):
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)

    monkeypatch.setattr(checkpoint.os, "fsync", fill_after_three)
    out = tmp_path / "run"
    assert _train(_write_config(tmp_path, n_timesteps=640), out) == 1
    err = capsys.readouterr().err
    assert "no space left to write" in err and f"sb3-erp train --resume {out}" in err
    assert not [p for p in out.rglob("*.tmp")]
    monkeypatch.setattr(checkpoint.os, "fsync", real)
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert read_metrics(out / "metrics.csv")[-1]["timesteps"] == 640


def test_full_disk_before_the_first_checkpoint_says_to_start_again(tmp_path, monkeypatch, capsys):
    import sb3_erp.common.checkpoint as checkpoint

    real = checkpoint.os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(checkpoint.os, "fsync", full)
    config = _write_config(tmp_path, n_timesteps=640)
    out = tmp_path / "run"
    assert _train(config, out) == 1
    err = capsys.readouterr().err
    assert "no checkpoint was written" in err and "--overwrite" in err and "--resume" not in err
    monkeypatch.setattr(checkpoint.os, "fsync", real)
    assert _train(config, out, "--overwrite") == 0


def test_adding_a_task_to_a_finished_step_budget_run_trains_it(tmp_path, capsys):
    """A finished run budgeted in steps grows by one task's share (budget / tasks) when a task is
    added, and trains it; --timesteps extends a step budget."""
    from sb3_erp.experiments.config import read_run_config

    config = _write_config(tmp_path, envs=["CartPole-v1"], jumpstart_iterations=2, n_timesteps=640)
    out = tmp_path / "run"
    assert _train(config, out) == 0
    before = read_metrics(out / "metrics.csv")
    assert main(["train", "--resume", str(out), "--add-task", "Acrobot-v1", "--no-progress"]) == 0
    assert "its budget grows by one task's share for Acrobot-v1 (n_timesteps 1,280)" in capsys.readouterr().out
    grown = read_metrics(out / "metrics.csv")
    assert read_run_config(out / "config.yml").n_timesteps == 1280 and grown[-1]["timesteps"] >= 1280
    assert {r["task"] for r in grown[len(before) :]} >= {"Acrobot-v1"}
    assert (out / "final_model.zip").is_file()
    # a step budget extended by --timesteps
    assert main(["train", "--resume", str(out), "--timesteps", "1600", "--no-progress"]) == 0
    assert read_metrics(out / "metrics.csv")[-1]["timesteps"] >= 1600
    assert main(["train", "--resume", str(out), "--timesteps", "100", "--no-progress"]) == 2
    assert "more than --timesteps 100" in capsys.readouterr().err


def test_task_eval_callback_on_make_vec_env_beside_a_batched_task_does_not_warn(recwarn):
    """CartPole-v1 trains on the batched classic-control VecEnv; an eval env from SB3's
    make_vec_env is the kind of env it stands in for."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_erp.envs.vec_batched import BatchedVecEnv

    model = MultiTaskPPO("BPNNPolicy", ["CartPole-v1", "Acrobot-v1"], n_envs=2, jumpstart_iterations=1, **SMALL)
    assert isinstance(model.task_raw_env("CartPole-v1"), BatchedVecEnv)
    evaluate = TaskEvalCallback(make_vec_env("CartPole-v1", n_envs=1, seed=5), task="CartPole-v1", eval_freq=50)
    model.learn(300, callback=[ERPCallback(window=2), evaluate])
    assert not [w for w in recwarn if "not of the same type" in str(w.message)]
    assert np.isfinite(evaluate.last_mean_reward)


def test_rl_zoo3s_enjoy_script_starts():
    """The single-task baselines go through rl-zoo3 (README); its enjoy script imports requests,
    which rl-zoo3 does not declare (sb3-erp does)."""
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "rl_zoo3.enjoy", "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "--algo" in result.stdout
