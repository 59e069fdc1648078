"""The command line end to end, at toy scale: reproduce (resumable), report, rl-zoo3."""

import subprocess
import sys
from pathlib import Path

import pytest

from sb3_erp.experiments.metrics import read_metrics
from sb3_erp.experiments.run import CHECKPOINT
from tests.test_reliability import tiny_config

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness


def run(cmd, **kwargs):
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kwargs)
    assert result.returncode == 0, result.stdout + result.stderr
    return result


def _reproduce(config, out, *extra):
    """``sb3-erp reproduce`` of two seeds of every method of ``config`` into ``out``."""
    return [
        sys.executable,
        "-m",
        "sb3_erp.experiments.cli",
        "reproduce",
        "--seeds",
        "2",
        "--config",
        str(config),
        "--out",
        str(out),
        *extra,
    ]


@pytest.fixture(scope="module")
def protocol(tmp_path_factory):
    root = tmp_path_factory.mktemp("protocol")
    config = tiny_config(root)
    cmd = _reproduce(config, root / "runs", "--jobs", "2")
    first = run(cmd)
    assert "0 of 6 runs already finished, 6 to run" in first.stdout
    again = run(cmd)
    assert "6 of 6 runs already finished, 0 to run" in again.stdout
    return root / "runs"


def test_reproduce_writes_every_run(protocol):
    for method in ("erp-bpnn", "random-bpnn", "random-mlp"):
        for seed in (0, 1):
            run_dir = protocol / method / f"seed{seed}"
            for name in ("config.yml", "run_info.json", "metrics.csv", "final_model.zip", CHECKPOINT):
                assert (run_dir / name).is_file(), run_dir / name
            assert len(list((run_dir / "best").glob("*.zip"))) == 3
            rows = read_metrics(run_dir / "metrics.csv")
            assert rows[-1]["episodes"] >= 66 and rows[-1]["phase"] == "main"
    # Different seeds, different runs; the two baselines choose tasks at random, ERP by progress.
    a = (protocol / "erp-bpnn/seed0/metrics.csv").read_text()
    assert a != (protocol / "erp-bpnn/seed1/metrics.csv").read_text()


def test_reproduce_resumes_unfinished_runs(protocol, tmp_path):
    """A run with a checkpoint but no final model is continued from it, not restarted."""
    import shutil

    runs = tmp_path / "runs"
    shutil.copytree(protocol, runs)
    run_dir = runs / "random-mlp" / "seed1"
    before = (run_dir / "metrics.csv").read_bytes()
    (run_dir / "final_model.zip").unlink()
    config = tiny_config(tmp_path)
    result = run(_reproduce(config, runs))
    assert "5 of 6 runs already finished, 1 to run" in result.stdout
    assert (run_dir / "final_model.zip").is_file() and (run_dir / "metrics.csv").read_bytes() == before
    from sb3_erp.experiments.run_folder import run_command

    assert "--resume" in run_command("random-mlp", 1, run_dir, str(config), None)


def test_report_writes_table_and_figures(protocol, tmp_path):
    out = tmp_path / "report"
    result = run(
        [
            sys.executable,
            "-m",
            "sb3_erp.experiments.cli",
            "report",
            str(protocol),
            "--out",
            str(out),
            "--path-episodes",
            "60",
            "--bootstrap-reps",
            "200",
        ]
    )
    names = ("table1.md", "table1.csv", "iqm.md", "fig4_metrics.png", "fig5_paths.png", "fig5_final_paths.png")
    for name in (*names, "fig6_selection.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    table = (out / "table1.md").read_text()
    assert "Episodic Return" in table and "Distance to Goal (cm)" in table and "-7.95 ± 0.48" in table
    # The toy runs stop at 66 episodes, so no column of the paper's thresholds is reached...
    assert "n/a" in table
    # ...but the CSV and IQM machinery work at thresholds that are.
    from sb3_erp.experiments import report as rpt

    runs = rpt.find_runs(protocol)
    metrics = {(m, s): read_metrics(d / "metrics.csv") for m, seeds in runs.items() for s, d in seeds.items()}
    value = rpt.value_at(metrics[("erp-bpnn", 0)], 60, "return")
    assert value is not None and value < 0
    assert "Traceback" not in result.stderr and "every cell is n/a" in result.stderr  # it says why


def test_iqm_over_run_by_task_scores():
    """rliable's IQM over the run x task matrix (not an interpolated mean of per-run means)."""
    import numpy as np

    from sb3_erp.experiments.stats import iqm

    assert iqm(np.array([[1.0, 2.0], [3.0, 4.0]])) == pytest.approx(2.5)
    assert iqm(np.array([[0.0, 1.0, 1.0, 1.0], [100.0, -100.0, 1.0, 1.0]])) == pytest.approx(1.0)


def test_rl_zoo3_trains_a_single_reacher(tmp_path):
    from sb3_erp.experiments.config import HYPERPARAMS_DIR

    cmd = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        "--algo",
        "ppo",
        "--gym-packages",
        "sb3_erp.envs",
        "--env",
        "sb3_erp/Reacher3DoF-v0",
        "--conf-file",
        str(HYPERPARAMS_DIR / "ppo.yml"),
        "-n",
        "1600",
        "--log-folder",
        str(tmp_path),
        "--eval-freq",
        "-1",
    ]
    run(cmd, cwd=tmp_path)
    assert list(tmp_path.glob("ppo/sb3_erp-Reacher3DoF-v0_1/*.zip"))


def test_report_evaluates_best_policies(protocol, tmp_path):
    from sb3_erp.experiments.policy_replay import evaluate_best, write_policy_eval

    run_dir = protocol / "erp-bpnn" / "seed0"
    mean_actions = evaluate_best(run_dir, None, deterministic=True, n_envs=2, per_env=1)
    assert set(mean_actions) == {"Reacher2DoF-v0", "Reacher3DoF-v0", "Reacher4DoF-v0"}
    for values in mean_actions.values():
        assert values["return"] < 0 and 0 < values["distance"] < 0.5
    # Mean actions on the same goals: the same numbers twice; sampled actions differ from them.
    assert evaluate_best(run_dir, None, deterministic=True, n_envs=2, per_env=1) == mean_actions
    assert evaluate_best(run_dir, None, deterministic=False, n_envs=2, per_env=1) != mean_actions
    text = write_policy_eval({"erp-bpnn": {0: run_dir}}, tmp_path)
    assert "mean (deterministic)" in text and "sampled (as in training)" in text
    assert (tmp_path / "policy_eval.md").read_text() == text


def test_policy_eval_states_the_sample_std(monkeypatch, tmp_path):
    from sb3_erp.experiments import policy_replay

    # Two seeds whose mean-over-arms return is -1 and -3: sample std 1.41 (the population's is 1.00).
    values = {Path("a"): -1.0, Path("b"): -3.0}
    monkeypatch.setattr(
        policy_replay,
        "evaluate_best",
        lambda run, episodes, deterministic: {"arm": {"return": values[run], "distance": 0.1, "path_deviation": 0.2}},
    )
    text = policy_replay.write_policy_eval({"erp-bpnn": {0: Path("a"), 1: Path("b")}}, tmp_path)
    assert "sample std (ddof 1)" in text
    assert "| erp-bpnn | mean (deterministic) | -2.00 ± 1.41 | 10.00 ± 0.00 | 20.00 ± 0.00 | 2 |" in text


def test_report_evaluates_final_policies(protocol, tmp_path):
    from sb3_erp.experiments.policy_replay import evaluate_final, write_final_eval
    from sb3_erp.experiments.report import find_runs

    runs = find_runs(protocol)
    text = write_final_eval(runs, tmp_path, episodes=2, bootstrap_reps=200)
    assert text is not None and (tmp_path / "final_eval.md").is_file()
    for name in ("Reacher2DoF-v0", "Reacher3DoF-v0", "Reacher4DoF-v0"):
        assert f"| {name} | " in text
    assert "(n=2)" in text  # two seeds a method
    # The same evaluation twice gives the same returns (mean actions, seeded envs).
    assert evaluate_final(runs["erp-bpnn"][0], 2) == evaluate_final(runs["erp-bpnn"][0], 2)


def test_reproduce_skips_runs_finished_in_committed_records(tmp_path):
    from sb3_erp.experiments.reproduce import recorded_finished

    (tmp_path / "erp-bpnn" / "seed0").mkdir(parents=True)
    (tmp_path / "erp-bpnn" / "seed0" / "STATUS").write_text("finished\n")
    (tmp_path / "erp-bpnn" / "seed1").mkdir(parents=True)
    (tmp_path / "erp-bpnn" / "seed1" / "STATUS").write_text("unfinished: 12 iterations\n")
    assert recorded_finished(tmp_path, "erp-bpnn", 0)
    assert not recorded_finished(tmp_path, "erp-bpnn", 1) and not recorded_finished(tmp_path, "random-mlp", 0)
    config = tiny_config(tmp_path)
    cmd = [
        sys.executable,
        "-m",
        "sb3_erp.experiments.cli",
        "reproduce",
        "--seeds",
        "1",
        "--methods",
        "erp-bpnn",
        "--config",
        str(config),
    ]
    result = run([*cmd, "--out", str(tmp_path / "runs"), "--records", str(tmp_path)])
    assert "1 of 1 runs already finished, 0 to run" in result.stdout


def test_a_command_without_the_harness_extra_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    """The command line's dependencies are an extra: a command that cannot import one names it
    and the install command, in one line; a missing module of anything else is still raised."""
    import sys

    import threadpoolctl

    from sb3_erp.experiments.cli import main

    monkeypatch.setitem(sys.modules, "threadpoolctl", None)  # as if not installed
    assert main(["metaworld", str(tmp_path), "--no-evaluate"]) == 2
    err = capsys.readouterr().err
    assert "sb3-erp metaworld needs threadpoolctl" in err and 'pip install "sb3-erp[harness]"' in err
    monkeypatch.setitem(sys.modules, "threadpoolctl", threadpoolctl)
    monkeypatch.setitem(sys.modules, "sb3_erp.experiments.metaworld_report", None)  # not a harness dependency
    with pytest.raises(ModuleNotFoundError):
        main(["metaworld", str(tmp_path), "--no-evaluate"])
