"""A run's run_info.json: what traces its numbers to the code and machine that made them."""

import builtins
import io
import json
import platform

import pytest

from sb3_erp.experiments import run as run_module

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness


def _fake_cpuinfo(monkeypatch, text):
    real_open = builtins.open

    def fake_open(path, *args, **kwargs):
        if str(path) == "/proc/cpuinfo":
            if text is None:
                raise FileNotFoundError(path)
            return io.StringIO(text)
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", fake_open)


def test_cpu_model_is_read_from_cpuinfo(monkeypatch):
    text = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\nflags\t: fpu\n"
    _fake_cpuinfo(monkeypatch, text)
    assert run_module.cpu_model() == "AMD EPYC 7B13"


def test_cpu_model_falls_back_without_cpuinfo(monkeypatch):
    _fake_cpuinfo(monkeypatch, None)
    monkeypatch.setattr(platform, "processor", lambda: "arm")
    assert run_module.cpu_model() == "arm"


def test_run_info_names_commit_versions_and_cpu(tmp_path, monkeypatch):
    _fake_cpuinfo(monkeypatch, "model name\t: Intel(R) Xeon(R) Processor @ 2.00GHz\n")
    run_module.save_run_info(tmp_path / "run_info.json")
    info = json.loads((tmp_path / "run_info.json").read_text())
    assert info["cpu"] == "Intel(R) Xeon(R) Processor @ 2.00GHz"
    assert {"commit", "torch", "numpy", "mujoco", "stable_baselines3", "started"} <= set(info)
