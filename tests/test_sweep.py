"""docs/results/sweep.sh: a run interrupted on one machine continues on another from its
committed snapshot, to the record an uninterrupted run gives."""

import gzip
import os
import shutil
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import pytest
import yaml

from sb3_erp.common.checkpoint import read_checkpoint
from sb3_erp.experiments.run import CHECKPOINT
from tests.test_reliability import tiny_config, train_cmd

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness

ROOT = Path(__file__).resolve().parents[1]


def git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout


def sweep(repo: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    cmd = ["bash", str(repo / "docs/results/sweep.sh"), *args]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    return result


def make_repo(path: Path, config: Path) -> Path:
    (path / "docs/results").mkdir(parents=True)
    shutil.copy(ROOT / "docs/results/sweep.sh", path / "docs/results/sweep.sh")
    git(path, "init", "-q")
    for key, value in (("user.email", "t@example.com"), ("user.name", "t")):
        git(path, "config", key, value)
    (path / "list.txt").write_text(f"{config} erp-bpnn 0 records\n")
    git(path, "add", ".")
    git(path, "commit", "-q", "-m", "start")
    return path


def budget(config: Path) -> int:
    return yaml.safe_load(config.read_text())["erp-bpnn"]["n_episodes"]


def snapshot_names(repo: Path) -> list[str]:
    with tarfile.open(repo / "records/erp-bpnn/seed0.partial.tar.gz") as snapshot:
        return snapshot.getnames()


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_a_run_continues_on_another_machine_from_its_committed_snapshot(tmp_path):
    config = tiny_config(tmp_path)
    repo, lean = make_repo(tmp_path / "repo", config), make_repo(tmp_path / "lean", config)
    runs_a = tmp_path / "machine_a"

    # Machine A: the run is stopped (SIGTERM: at the end of an iteration) after its first checkpoint.
    out_a = runs_a / "erp-bpnn" / "seed0"
    proc = subprocess.Popen(train_cmd(config, out_a), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while not (out_a / CHECKPOINT).exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=300)
    assert (out_a / CHECKPOINT).exists() and not (out_a / "final_model.zip").exists()
    assert (out_a / "best").is_dir()

    # The snapshot, with the best models and without them (--no-best).
    for target, options in ((repo, []), (lean, ["--no-best"])):
        printed = sweep(target, "--snapshot", *options, str(target / "list.txt"), str(runs_a), str(ROOT)).stdout
        assert "snapshot committed" in printed
        assert git(target, "show", "--name-only", "--format=").split() == ["records/erp-bpnn/seed0.partial.tar.gz"]
    # --status: where the run stands, from the local checkpoint, then from the snapshot alone.
    steps = f"{read_checkpoint(out_a / CHECKPOINT)['data']['num_episodes']:,} of {budget(config):,} episodes"
    status = sweep(repo, "--status", str(repo / "list.txt"), str(runs_a)).stdout
    assert status == f"erp-bpnn seed 0: stopped, local checkpoint, {steps}\n"
    nowhere = tmp_path / "no_runs_here"
    status = sweep(repo, "--status", str(repo / "list.txt"), str(nowhere)).stdout
    assert status == f"erp-bpnn seed 0: committed snapshot, {steps}\n"
    assert not nowhere.exists() and git(repo, "status", "--porcelain") == ""
    assert CHECKPOINT in snapshot_names(repo) and any(name.startswith("best") for name in snapshot_names(repo))
    assert CHECKPOINT in snapshot_names(lean) and not any(name.startswith("best") for name in snapshot_names(lean))

    # Machine B: no local folder; the sweep resumes from each snapshot and records the finished run.
    reference = tmp_path / "reference"
    subprocess.run(train_cmd(config, reference), cwd=ROOT, check=True, capture_output=True, timeout=600)
    for target in (repo, lean):
        printed = sweep(target, str(target / "list.txt"), str(tmp_path / f"machine_b_{target.name}"), str(ROOT)).stdout
        assert "resumed from the committed snapshot" in printed
        assert "records/erp-bpnn/seed0.partial.tar.gz" not in git(target, "ls-files")
        assert (target / "records/erp-bpnn/seed0/STATUS").read_text().strip() == "finished"
        assert git(target, "status", "--porcelain", "records") == ""
        assert sweep(target, "--status", str(target / "list.txt"), str(runs_a)).stdout == "erp-bpnn seed 0: recorded\n"
        # The same metrics as one uninterrupted run.
        recorded = gzip.decompress((target / "records/erp-bpnn/seed0/metrics.csv.gz").read_bytes())
        assert recorded == (reference / "metrics.csv").read_bytes()


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_a_second_sweep_of_the_list_skips_the_run_another_process_trains(tmp_path):
    import json
    import socket

    config = tiny_config(tmp_path)
    repo = make_repo(tmp_path / "repo", config)
    (repo / "list.txt").write_text(f"{config} erp-bpnn 0 records\n{config} erp-bpnn 1 records\n")
    runs = tmp_path / "runs"
    # Seed 0's folder is held by a live process on this host (this test's), as a first sweep's run is.
    (runs / "erp-bpnn" / "seed0").mkdir(parents=True)
    lock = runs / "erp-bpnn" / "seed0" / ".lock"
    lock.write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}))
    printed = sweep(repo, str(repo / "list.txt"), str(runs), str(ROOT)).stdout
    assert "erp-bpnn seed 0: being trained by another process" in printed
    status = sweep(repo, "--status", str(repo / "list.txt"), str(runs)).stdout
    assert status == "erp-bpnn seed 0: training here, no checkpoint yet\nerp-bpnn seed 1: recorded\n"
    assert not (repo / "records/erp-bpnn/seed0").exists() and lock.exists()
    assert (repo / "records/erp-bpnn/seed1/STATUS").read_text().strip() == "finished"
    # Once its holder is gone, the run is anyone's: the lock is stale, and the next sweep trains it.
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    lock.write_text(json.dumps({"pid": gone.pid, "host": socket.gethostname(), "since": time.time()}))
    printed = sweep(repo, str(repo / "list.txt"), str(runs), str(ROOT)).stdout
    assert "skipped" not in printed and (repo / "records/erp-bpnn/seed0/STATUS").read_text().strip() == "finished"
