"""Continual World's metrics and the lifelong sequence runner on a tiny budget."""

import json

import numpy as np
import pytest

from sb3_erp.experiments import lifelong
from sb3_erp.experiments.report import ReportError

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness

TINY = lifelong.TaskSequence(
    ("sb3_erp/Reacher2DoF-v0", "sb3_erp/Reacher3DoF-v0"),
    "hyperparams/reacher.yml",
    "random-bpnn",
    stage_timesteps=600,
    eval_episodes=4,
    curve_points=2,
    curve_episodes=2,
    overrides=dict(n_envs=2, n_steps=50, batch_size=50, n_epochs=1, jumpstart_iterations=2, window=2),
)


def _record(method: str, seed: int, curves: list[list[float]]) -> dict:
    success = [[c[-1] if j <= k else None for j, c in enumerate(curves)] for k in range(len(curves))]
    return {"method": method, "seed": seed, "tasks": ["a", "b"], "success": success, "curves": curves}


def test_report_pairs_each_method_with_its_seeds_scratch_run(tmp_path):
    for seed, (scratch, grown) in enumerate([([0.0, 0.9], [0.5, 0.95]), ([0.0, 0.6], [0.5, 0.8])]):
        for method, b in [("scratch", scratch), ("progressive", grown)]:
            (tmp_path / method).mkdir(exist_ok=True)
            record = _record(method, seed, [[1.0, 1.0], list(b)])
            (tmp_path / method / f"seed{seed}.json").write_text(json.dumps(record))
    table = lifelong.report(tmp_path)
    # Continual World's forward transfer from seed-averaged AUCs: task b 0.6875 (0.725, 0.65)
    # against scratch's 0.375 (0.45, 0.3): (0.6875 - 0.375) / 0.625 = 0.5; task a's scratch AUC
    # is 1: n/a. Forgetting over both tasks: 0. Gains paired by seed over both tasks: 0.1375
    # and 0.175, mean 0.156.
    row = next(line for line in table.splitlines() if line.startswith("| progressive |"))
    assert "| 0.00 [0.00, 0.00] | 0.50 [" in row and "| 0.16 [0.14, " in row and "(2) |" in row
    assert "| progressive | n/a | 0.50 |" in table and "| progressive | 0.00 | 0.31 |" in table


def test_report_of_an_empty_folder_says_so(tmp_path):
    with pytest.raises(ReportError, match="no lifelong records"):
        lifelong.report(tmp_path / "missing")


@pytest.mark.parametrize("method", lifelong.METHODS)
def test_every_method_runs_and_progressive_forgets_nothing(method):
    record = lifelong.run_sequence("tiny", method, 0, TINY)
    p = np.array(record["success"], dtype=float)
    assert p.shape == (2, 2) and len(record["curves"]) == 2 and all(len(c) == 2 for c in record["curves"])
    assert np.all((p[~np.isnan(p)] >= 0) & (p[~np.isnan(p)] <= 1))
    if method == "progressive":
        assert p[1, 0] == p[0, 0]  # the first task's module did not move: same evaluation
    if method == "joint":
        assert not np.isnan(p).any()


def test_records_and_report(tmp_path, monkeypatch):
    monkeypatch.setitem(lifelong.SEQUENCES, "tiny", TINY)
    written = lifelong.run("tiny", ["scratch", "progressive"], [0], tmp_path)
    assert [p.relative_to(tmp_path).as_posix() for p in written] == ["scratch/seed0.json", "progressive/seed0.json"]
    assert lifelong.run("tiny", ["scratch", "progressive"], [0], tmp_path) == []  # resumable: nothing left
    table = lifelong.report(tmp_path)
    assert "| progressive | 1 |" in table and "| scratch | 1 |" in table


@pytest.mark.parametrize("method", ["progressive", "finetune"])
def test_a_killed_run_continues_to_the_same_record(tmp_path, method, monkeypatch):
    """Stopped after its first curve point and again at the second stage's start, the run started
    again from its folder gives the record of an uninterrupted one. Each "success" here is the
    sum of the model's parameters, so any difference in training shows."""

    def parameter_sum(model, task, env, episodes, success_distance):
        return float(sum(p.detach().double().sum() for p in model.policy.parameters()))

    monkeypatch.setattr(lifelong, "success_rate", parameter_sum)
    whole = lifelong.run_sequence("tiny", method, 1, TINY)
    calls = {"n": 0}
    original = lifelong._learn_to

    def stop_at(model, timesteps, stops=(2, 4)):
        calls["n"] += 1
        if calls["n"] in stops:
            raise KeyboardInterrupt
        original(model, timesteps)

    work = tmp_path / "partial"
    for _ in range(2):
        with pytest.raises(KeyboardInterrupt):
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(lifelong, "_learn_to", stop_at)
                lifelong.run_sequence("tiny", method, 1, TINY, work_dir=work)
    assert (work / "progress.json").is_file() and len(list(work.glob("*.ckpt"))) == 1
    resumed = lifelong.run_sequence("tiny", method, 1, TINY, work_dir=work)
    np.testing.assert_array_equal(resumed["success"], whole["success"])
    assert resumed["curves"] == whole["curves"]


def test_a_run_continues_from_its_snapshot_on_another_machine(tmp_path, monkeypatch):
    """Killed after its first curve point, snapshotted, its local folder gone (a new machine): run
    again, it continues from the snapshot to the record of an uninterrupted run and removes it."""
    import json
    import shutil

    def parameter_sum(model, task, env, episodes, success_distance):
        return float(sum(p.detach().double().sum() for p in model.policy.parameters()))

    monkeypatch.setattr(lifelong, "success_rate", parameter_sum)
    monkeypatch.setitem(lifelong.SEQUENCES, "tiny", TINY)
    whole = lifelong.run_sequence("tiny", "progressive", 1, TINY)
    original = lifelong._learn_to
    calls = {"n": 0}

    def stop_at_second(model, timesteps):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        original(model, timesteps)

    with pytest.raises(KeyboardInterrupt):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(lifelong, "_learn_to", stop_at_second)
            lifelong.run("tiny", ["progressive"], [1], tmp_path)
    assert lifelong.snapshot(tmp_path) == [tmp_path / "progressive" / "seed1.partial.tar.gz"]
    first_start = json.loads((tmp_path / "progressive" / "seed1.partial" / "run_info.json").read_text())
    shutil.rmtree(tmp_path / "progressive" / "seed1.partial")
    learnt = []
    monkeypatch.setattr(lifelong, "_learn_to", lambda model, timesteps: (learnt.append(timesteps), original(model, timesteps)))
    assert lifelong.run("tiny", ["progressive"], [1], tmp_path) == [tmp_path / "progressive" / "seed1.json"]
    assert len(learnt) == 3  # of 4 curve points: the first came from the snapshot
    record = json.loads((tmp_path / "progressive" / "seed1.json").read_text())
    np.testing.assert_array_equal(np.array(record["success"], dtype=float), whole["success"])
    assert record["run_info"] == first_start and record["finished"]["started"] >= first_start["started"]
    assert record["curves"] == whole["curves"]
    assert sorted(p.name for p in (tmp_path / "progressive").iterdir()) == ["seed1.json"]


@pytest.fixture
def repo(tmp_path):
    """An empty git repository with a committer."""
    import subprocess

    repo = tmp_path / "repo"
    repo.mkdir()
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    for key, value in (("user.email", "t@example.com"), ("user.name", "t")):
        subprocess.run(["git", "-C", str(repo), "config", key, value], check=True)
    return repo


def test_commit_of_a_record_removes_its_committed_snapshot(repo):
    import subprocess

    from sb3_erp.experiments.cli import _git_commit

    (repo / "joint").mkdir()
    snapshot = repo / "joint" / "seed2.partial.tar.gz"
    snapshot.write_bytes(b"packed")
    _git_commit(snapshot, "snapshot")
    snapshot.unlink()
    (repo / "joint" / "seed2.json").write_text("{}")
    _git_commit(repo / "joint" / "seed2.json")
    show = subprocess.run(["git", "-C", str(repo), "show", "--name-status", "--format="], capture_output=True, text=True)
    assert sorted(show.stdout.split()) == sorted(["A", "joint/seed2.json", "D", "joint/seed2.partial.tar.gz"])
    status = subprocess.run(["git", "-C", str(repo), "status", "--porcelain"], capture_output=True, text=True)
    assert status.stdout == ""


def test_commit_of_a_record_lands_in_the_repository_holding_it(repo, tmp_path, monkeypatch):
    import subprocess

    from sb3_erp.experiments.cli import _git_commit

    (repo / "progressive").mkdir()
    (repo / "unrelated.txt").write_text("staged elsewhere, not committed with the record")
    subprocess.run(["git", "-C", str(repo), "add", "unrelated.txt"], check=True)
    record = repo / "progressive" / "seed0.json"
    record.write_text("{}")
    monkeypatch.chdir(tmp_path)  # the code runs outside the repository
    _git_commit(record)
    files = subprocess.run(["git", "-C", str(repo), "show", "--name-only", "--format="], capture_output=True, text=True)
    assert files.stdout.split() == ["progressive/seed0.json"]


def test_report_on_records_with_and_without_a_scratch_reference(tmp_path):
    import json

    nan = float("nan")

    def write(method, seed, success, curves):
        (tmp_path / method).mkdir(exist_ok=True)
        record = {"method": method, "seed": seed, "success": success, "curves": curves}
        (tmp_path / method / f"seed{seed}.json").write_text(json.dumps(record))

    write("scratch", 0, [[0.4, nan], [nan, 0.6]], [[0.2, 0.4], [0.2, 0.6]])
    write("progressive", 0, [[0.4, nan], [0.4, 0.8]], [[0.2, 0.4], [0.6, 1.0]])
    write("progressive", 1, [[0.5, nan], [0.5, 0.7]], [[0.1, 0.5], [0.5, 0.9]])  # no scratch seed 1
    table = lifelong.report(tmp_path)
    summary = table.split("\n\n")[1]
    rows = {line.split(" | ")[0].strip("| "): line for line in summary.splitlines()[2:]}
    # progressive: average performance over both seeds (0.6, 0.6); Continual World's forgetting
    # over both tasks 0. Its forward transfer from the seed-averaged AUCs (0.3, 0.75) against
    # scratch's (0.3, 0.4): task 0 0 / 0.7 = 0, task 1 0.35 / 0.6 = 0.583, mean 0.29; seeds
    # resampled, task 1's AUC is 0.8, 0.75 or 0.7 (1/4, 1/2, 1/4): the 90% interval [0.25, 0.33].
    # AUC gain on the one seed with a scratch record: task 0 0, task 1 0.4, mean 0.2 (p = 1).
    assert rows["progressive"] == (
        "| progressive | 2 | 0.60 ± 0.00 | 0.00 [0.00, 0.00] | 0.29 [0.25, 0.33] | 0.20 [0.20, 0.20] (1) | 1.000 |"
    )
    assert rows["scratch"] == "| scratch | 1 | 0.50 | n/a | n/a | n/a | n/a |"
    assert "| method | task 0 | task 1 |" in table and "| progressive | 0.00 | 0.58 |" in table


def test_continual_worlds_forgetting_counts_every_task():
    p = np.array([[0.8, np.nan, np.nan], [0.6, 0.9, np.nan], [0.5, 0.7, 1.0]])
    # (0.3 + 0.2 + 0) / 3, where averaging over the first N - 1 tasks gives 0.25
    assert lifelong.forgetting_cw(p) == pytest.approx(0.5 / 3)
    transfer, per_task = lifelong.forward_transfer_cw(np.array([[0.4, 1.0], [0.6, 0.5]]), np.array([[0.2, 1.0], [0.4, 1.0]]))
    # seed-averaged: task 0 (0.5 - 0.3) / 0.7; task 1's reference AUC is 1: undefined, left out
    assert per_task[0] == pytest.approx(0.2 / 0.7) and np.isnan(per_task[1]) and transfer == pytest.approx(0.2 / 0.7)


def test_joint_trains_its_budget_and_evaluates_once(monkeypatch):
    # Under random choice the main loop's evaluation only spends budget: joint runs it once.
    from sb3_erp.mt_ppo import MultiTaskPPO

    evaluated = []
    original = MultiTaskPPO._evaluate

    def counting(self, tasks, callback):
        evaluated.append(list(tasks))
        return original(self, tasks, callback)

    monkeypatch.setattr(MultiTaskPPO, "_evaluate", counting)
    record = lifelong.run_sequence("tiny", "joint", 0, TINY)
    assert len(evaluated) == 1
    # 2 tasks x 600 steps over 100-step rollouts: more main-loop iterations than eval_every allows.
    assert record["overrides"]["eval_every"] == 2 * 600 // 100 + 1
