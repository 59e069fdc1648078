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

from sb3_erp.experiments.run import CHECKPOINT
from tests.test_reliability import tiny_config, train_cmd

ROOT = Path(__file__).resolve().parents[1]


def git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout


def sweep(repo: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    cmd = ["bash", str(repo / "docs/results/sweep.sh"), *args]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    return result


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
@pytest.mark.parametrize("best", [True, False], ids=["with-best-models", "no-best"])
def test_a_run_continues_on_another_machine_from_its_committed_snapshot(tmp_path, best):
    repo = tmp_path / "repo"
    (repo / "docs/results").mkdir(parents=True)
    shutil.copy(ROOT / "docs/results/sweep.sh", repo / "docs/results/sweep.sh")
    git(repo, "init", "-q")
    for key, value in (("user.email", "t@example.com"), ("user.name", "t")):
        git(repo, "config", key, value)
    git(repo, "add", ".")
    git(repo, "commit", "-q", "-m", "start")
    config = tiny_config(tmp_path)
    runs_a = tmp_path / "machine_a"
    (repo / "list.txt").write_text(f"{config} erp-bpnn 0 records\n")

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
    options = [] if best else ["--no-best"]
    printed = sweep(repo, "--snapshot", *options, str(repo / "list.txt"), str(runs_a), str(ROOT)).stdout
    assert "snapshot committed" in printed
    assert git(repo, "show", "--name-only", "--format=").split() == ["records/erp-bpnn/seed0.partial.tar.gz"]
    with tarfile.open(repo / "records/erp-bpnn/seed0.partial.tar.gz") as snapshot:
        names = snapshot.getnames()
    assert CHECKPOINT in names and any(name.startswith("best") for name in names) == best

    # Machine B: no local folder; the sweep resumes from the snapshot and records the finished run.
    printed = sweep(repo, str(repo / "list.txt"), str(tmp_path / "machine_b"), str(ROOT)).stdout
    assert "resumed from the committed snapshot" in printed
    assert "records/erp-bpnn/seed0.partial.tar.gz" not in git(repo, "ls-files")
    assert (repo / "records/erp-bpnn/seed0/STATUS").read_text().strip() == "finished"
    assert git(repo, "status", "--porcelain", "records") == ""

    # The same metrics as one uninterrupted run.
    reference = tmp_path / "reference"
    subprocess.run(train_cmd(config, reference), cwd=ROOT, check=True, capture_output=True, timeout=600)
    recorded = gzip.decompress((repo / "records/erp-bpnn/seed0/metrics.csv.gz").read_bytes())
    assert recorded == (reference / "metrics.csv").read_bytes()
