"""``reproduce --backend ray`` on a local Ray instance (2 CPUs): the same runs as ``--jobs``,
finished runs skipped, a killed training retried and resumed. Needs ``pip install "sb3-erp[ray]"``
(``.ci/run`` installs it and runs these)."""

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sb3_erp.experiments.errors import MissingExtraError
from sb3_erp.experiments.ray_backend import require_ray
from tests.test_reliability import tiny_config

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness

# Guards against a hang, not speed limits: a Ray cluster starting beside other tests (pytest-xdist)
# on a loaded 2-core machine has taken over 15 minutes for the 6-run protocol.
HANG_S = 1800


def _reproduce(config, out, *extra, methods=("erp-bpnn", "random-bpnn", "random-mlp"), seeds=2):
    cmd = [sys.executable, "-m", "sb3_erp.experiments.cli", "reproduce", "--seeds", str(seeds), "--jobs", "2"]
    cmd += ["--methods", *methods, "--config", str(config), "--out", str(out), *extra]
    return cmd


def _ok(cmd):
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=HANG_S)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def test_without_ray_backend_ray_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails, as when it is not installed
    with pytest.raises(MissingExtraError, match=r'pip install "sb3-erp\[ray\]"'):
        require_ray()
    from sb3_erp.experiments.reproduce import reproduce

    with pytest.raises(MissingExtraError):
        reproduce(["erp-bpnn"], [0], Path("unused"), backend="ray")


needs_ray = pytest.mark.skipif(
    importlib.util.find_spec("ray") is None, reason='the Ray backend\'s tests need pip install "sb3-erp[ray]"'
)


@needs_ray
def test_ray_protocol_equals_local_jobs_and_skips_finished_runs(tmp_path):
    config = tiny_config(tmp_path)
    _ok(_reproduce(config, tmp_path / "local"))
    first = _ok(_reproduce(config, tmp_path / "ray", "--backend", "ray"))
    assert "0 of 6 runs already finished, 6 to run" in first
    assert "6 runs on Ray (2 CPUs)" in first and "6 done, 0 running, 0 failed, 0 waiting" in first
    for method in ("erp-bpnn", "random-bpnn", "random-mlp"):
        for seed in (0, 1):
            run = f"{method}/seed{seed}"
            ray_metrics = (tmp_path / "ray" / run / "metrics.csv").read_bytes()
            assert ray_metrics == (tmp_path / "local" / run / "metrics.csv").read_bytes(), run
            assert (tmp_path / "ray" / run / "final_model.zip").is_file()
    again = _ok(_reproduce(config, tmp_path / "ray", "--backend", "ray"))
    assert "6 of 6 runs already finished, 0 to run" in again


def _training_pid(run_dir: Path) -> int | None:
    """The pid of the ``sb3-erp train`` process writing ``run_dir``, if one runs."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            args = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"train" in args and str(run_dir).encode() in args:
            return int(entry.name)
    return None


def _rows(path: Path) -> int:
    return len(path.read_text().splitlines()) - 1 if path.exists() else 0


def _parent(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


@needs_ray
@pytest.mark.parametrize("victim", ["training", "ray worker"])
def test_a_killed_training_is_retried_and_resumes_byte_identical(tmp_path, victim):
    """kill -9 of the training process, or of the Ray worker running it (the training dies with it)."""
    config = tiny_config(tmp_path, n_episodes=200)
    _ok(_reproduce(config, tmp_path / "local", methods=["erp-bpnn"], seeds=1))
    run_dir = tmp_path / "ray" / "erp-bpnn" / "seed0"
    proc = subprocess.Popen(
        _reproduce(config, tmp_path / "ray", "--backend", "ray", methods=["erp-bpnn"], seeds=1),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    start = time.time()
    while _rows(run_dir / "metrics.csv") < 20:  # into the run, past several checkpoints
        assert proc.poll() is None, proc.stdout.read()
        assert time.time() - start < HANG_S / 2
        time.sleep(0.05)
    pid = _training_pid(run_dir)
    assert pid is not None
    os.kill(pid if victim == "training" else _parent(pid), signal.SIGKILL)
    out, _ = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 0, out
    assert "1 done, 0 running, 0 failed" in out
    log = (run_dir / "train.log").read_text()
    assert log.count("reproduce (ray, starting)") == 1, log
    assert log.count("reproduce (ray, resuming from the checkpoint)") == 1, log  # Ray's retry
    assert (run_dir / "metrics.csv").read_bytes() == (tmp_path / "local" / "erp-bpnn" / "seed0" / "metrics.csv").read_bytes()
