"""Checkpoints, resume, determinism and clear errors on bad input."""

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_erp import MultiTaskPPO
from sb3_erp.common.checkpoint import CheckpointError, atomic_save
from sb3_erp.envs import make_reacher_tasks
from sb3_erp.experiments.config import DEFAULT_CONFIG, ConfigError, TrainConfig, load_config, validate
from sb3_erp.experiments.run import CHECKPOINT, LEGACY_CHECKPOINT

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness

# A tiny protocol: 2 envs x 50 steps, jumpstart 5 per task, then ~6 main-loop iterations.
TINY = dict(n_envs=2, n_steps=50, batch_size=50, n_epochs=1, jumpstart_iterations=5, window=5, n_episodes=66)


def tiny_config(tmp_path: Path, **overrides) -> Path:
    base = yaml.safe_load(DEFAULT_CONFIG.read_text())
    content = {name: {**entry, **TINY, **overrides} for name, entry in base.items()}
    path = tmp_path / "tiny.yml"
    path.write_text(yaml.safe_dump(content))
    return path


def train_cmd(config: Path, out: Path, method: str = "erp-bpnn", seed: int = 0) -> list[str]:
    return [
        sys.executable,
        "-m",
        "sb3_erp.experiments.cli",
        "train",
        "--method",
        method,
        "--config",
        str(config),
        "--out",
        str(out),
        "--seed",
        str(seed),
        "--no-progress",
    ]


def run(cmd, **kwargs):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, **kwargs)


# --- determinism and resume ---------------------------------------------------------------


def test_same_seed_same_metrics_in_fresh_processes(tmp_path):
    config = tiny_config(tmp_path)
    for name in ("a", "b"):
        result = run(train_cmd(config, tmp_path / name))
        assert result.returncode == 0, result.stderr
    a, b = (tmp_path / "a" / "metrics.csv").read_bytes(), (tmp_path / "b" / "metrics.csv").read_bytes()
    assert a == b and len(a.splitlines()) == 22  # header + 15 jumpstart + 6 main iterations
    header = a.splitlines()[0].decode().split(",")
    for column in (
        "iteration",
        "episodes",
        "timesteps",
        "phase",
        "task",
        "Reacher4DoF-v0/best_path_deviation",
        "Reacher2DoF-v0/erp",
    ):
        assert column in header
    other = run(train_cmd(config, tmp_path / "c", seed=1))
    assert other.returncode == 0 and (tmp_path / "c" / "metrics.csv").read_bytes() != a


def _wait_for_rows(path: Path, rows: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    start = time.time()
    while time.time() - start < timeout:
        if path.exists() and len(path.read_text().splitlines()) > rows:
            return
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.05)
    raise AssertionError(f"{path} never reached {rows} rows")


@pytest.mark.parametrize("method", ["erp-bpnn", "random-mlp"])
def test_sigterm_then_resume_matches_uninterrupted(tmp_path, method):
    config = tiny_config(tmp_path)
    assert run(train_cmd(config, tmp_path / "full", method)).returncode == 0
    proc = subprocess.Popen(
        train_cmd(config, tmp_path / "cut", method), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    _wait_for_rows(tmp_path / "cut" / "metrics.csv", 17, proc)  # into the main loop
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "checkpoint saved" in err and "--resume" in err
    assert not (tmp_path / "cut" / "final_model.zip").exists()
    resumed = run(
        [sys.executable, "-m", "sb3_erp.experiments.cli", "train", "--resume", str(tmp_path / "cut"), "--no-progress"]
    )
    assert resumed.returncode == 0, resumed.stderr
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == (tmp_path / "full" / "metrics.csv").read_bytes()


KILL_DURING_WRITE = """
import os, sys, time
import sb3_erp.common.checkpoint as ckpt
real_fsync = os.fsync
calls = {"n": 0}
def slow_fsync(fd):
    calls["n"] += 1
    if calls["n"] == int(sys.argv[2]):
        open(sys.argv[1], "w").write("writing")
        time.sleep(600)  # killed here, halfway through writing a checkpoint
    real_fsync(fd)
ckpt.os.fsync = slow_fsync
from sb3_erp.experiments.cli import main
sys.exit(main(sys.argv[3:]))
"""


def test_sigkill_during_checkpoint_write_resumes_from_previous(tmp_path):
    config = tiny_config(tmp_path)
    assert run(train_cmd(config, tmp_path / "full")).returncode == 0
    marker = tmp_path / "marker"
    script = tmp_path / "kill_during_write.py"
    script.write_text(KILL_DURING_WRITE)
    # Checkpoints are written every iteration (plus best models, which also fsync): the 20th
    # fsync lands somewhere in the run, inside a checkpoint or best-model write.
    proc = subprocess.Popen([sys.executable, str(script), str(marker), "20", *train_cmd(config, tmp_path / "cut")[3:]])
    start = time.time()
    while not marker.exists():
        assert proc.poll() is None and time.time() - start < 120
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    cut = tmp_path / "cut"
    leftovers = [p.name for p in cut.iterdir() if p.name.endswith(".tmp")] + [
        p.name for p in (cut / "best").iterdir() if p.name.endswith(".tmp")
    ]
    assert leftovers, "the kill should have interrupted a write"
    # The previous checkpoint is intact and loads; resuming gives the uninterrupted run's metrics.
    MultiTaskPPO.load_checkpoint(cut / CHECKPOINT, envs=make_reacher_tasks(n_envs=2, seed=0))
    resumed = run([sys.executable, "-m", "sb3_erp.experiments.cli", "train", "--resume", str(cut), "--no-progress"])
    assert resumed.returncode == 0, resumed.stderr
    assert (cut / "metrics.csv").read_bytes() == (tmp_path / "full" / "metrics.csv").read_bytes()


# --- corrupt files ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def saved_files(tmp_path_factory):
    """A model archive (``save``) and a run checkpoint (``save_checkpoint``) of the same model."""
    root = tmp_path_factory.mktemp("model")
    model = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2), n_steps=50, batch_size=50, jumpstart_iterations=1)
    atomic_save(model, root / "model.zip")
    model.save_checkpoint(root / CHECKPOINT)
    return {"model": root / "model.zip", "checkpoint": root / CHECKPOINT}


def _damaged(data: bytes, damage: str) -> bytes:
    if damage == "truncate":
        return data[: len(data) // 2]
    if damage == "flip":
        mid = len(data) // 3
        return data[:mid] + bytes([data[mid] ^ 0xFF]) + data[mid + 1 :]
    if damage == "garbage":
        return os.urandom(4096)
    if damage == "empty":
        return b""
    import zipfile

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as z:
        z.writestr("hello.txt", "not a model")
    return buffer.getvalue()


DAMAGES = ["truncate", "flip", "garbage", "empty", "foreign_zip"]


@pytest.mark.parametrize("damage", DAMAGES)
def test_corrupt_model_files_give_a_clear_error(tmp_path, saved_files, damage):
    bad = tmp_path / "bad.zip"
    bad.write_bytes(_damaged(saved_files["model"].read_bytes(), damage))
    with pytest.raises(CheckpointError, match=str(bad.name)):
        MultiTaskPPO.load(bad, envs=make_reacher_tasks(n_envs=2))


@pytest.mark.parametrize("damage", [*DAMAGES, "model_archive"])
@pytest.mark.parametrize("name", [CHECKPOINT, LEGACY_CHECKPOINT])
def test_corrupt_checkpoints_give_a_clear_error(tmp_path, saved_files, damage, name):
    kind = "checkpoint" if name == CHECKPOINT else "model"
    if damage == "model_archive":  # a whole file of the other kind
        data = saved_files["model" if kind == "checkpoint" else "checkpoint"].read_bytes()
    else:
        data = _damaged(saved_files[kind].read_bytes(), damage)
    bad = tmp_path / name
    bad.write_bytes(data)
    with pytest.raises(CheckpointError, match=name) as error:
        if kind == "checkpoint":
            MultiTaskPPO.load_checkpoint(bad, envs=make_reacher_tasks(n_envs=2))
        else:
            MultiTaskPPO.load(bad, envs=make_reacher_tasks(n_envs=2))
    if damage == "model_archive" and kind == "model":  # a checkpoint given to load: say what to use
        assert "load_checkpoint" in str(error.value)
    # The command line reports it without a traceback.
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.yml").write_text(yaml.safe_dump(TrainConfig(**TINY).to_dict()))
    (run_dir / name).write_bytes(data)
    result = run([sys.executable, "-m", "sb3_erp.experiments.cli", "train", "--resume", str(run_dir), "--no-progress"])
    assert result.returncode == 2 and name in result.stderr and "Traceback" not in result.stderr


# --- bad configs --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"learning_rte": 1e-3}, "unknown key 'learning_rte' (did you mean 'learning_rate'?)"),
        ({"n_steps": "100"}, "n_steps must be int, got '100'"),
        ({"normalize": 1}, "normalize must be bool"),
        ({"n_envs": True}, "n_envs must be int, got True"),
        ({"batch_size": 3000}, "(n_steps x n_envs = 2048 x 1 = 2048), got 3000"),  # SB3's defaults
        ({"window": 1, "jumpstart_iterations": 20}, "window must be >= 2"),
        ({"gamma": 1.5}, "gamma must be in (0, 1]"),
        ({"learning_rate": "exp_0.1"}, "learning_rate must be > 0 or 'lin_<value>'"),
        ({"envs": ["sb3_erp/Reacher5DoF-v0"]}, "unknown env id 'sb3_erp/Reacher5DoF-v0' (did you mean"),
        ({"policy": "MlpPolicy"}, "policy must be one of"),
        ({"policy_kwargs": "dict(net_arch=[2, 2"}, "policy_kwargs"),
        ({"task_selection": "greedy"}, "task_selection must be one of"),
    ],
)
def test_config_errors_name_file_key_and_expectation(tmp_path, overrides, message):
    path = tiny_config(tmp_path)
    content = yaml.safe_load(path.read_text())
    content["erp-bpnn"] = {
        **{k: v for k, v in content["erp-bpnn"].items() if k not in ("n_envs", "n_steps", "batch_size")},
        **overrides,
    }
    path.write_text(yaml.safe_dump(content))
    with pytest.raises(ConfigError) as info:
        load_config(path, "erp-bpnn")
    assert str(path) in str(info.value) and "[erp-bpnn]" in str(info.value)
    assert message in str(info.value)


def test_unknown_method_and_file(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown method 'erp-bpn'.*did you mean 'erp-bpnn'"):
        load_config(DEFAULT_CONFIG, "erp-bpn")
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "missing.yml", "erp-bpnn")
    broken = tmp_path / "broken.yml"
    broken.write_text("erp-bpnn: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(broken, "erp-bpnn")
    result = run([sys.executable, "-m", "sb3_erp.experiments.cli", "train", "--method", "erp-bpn", "--no-progress"])
    assert result.returncode == 2 and "did you mean 'erp-bpnn'" in result.stderr and "Traceback" not in result.stderr


def test_shipped_configs_validate():
    for method in ("erp-bpnn", "random-bpnn", "random-mlp"):
        config = load_config(DEFAULT_CONFIG, method)
        assert config.n_envs * config.n_steps == 800 and config.jumpstart_iterations == 20 and config.window == 5


def test_every_entry_of_every_shipped_config_loads():
    import yaml

    from sb3_erp.envs import metaworld
    from sb3_erp.experiments.config import HYPERPARAMS_DIR

    files = sorted(HYPERPARAMS_DIR.glob("*.yml"))
    assert len(files) >= 10
    for path in files:
        if "Meta-World/" in path.read_text() and not metaworld.available():
            continue  # checked in the environment with metaworld
        entries = yaml.safe_load(path.read_text())
        if not any("envs" in entry for entry in entries.values()):
            continue  # rl-zoo3's own format (ppo.yml), for python -m rl_zoo3.train
        for method in entries:
            config = load_config(path, method)
            assert config.n_timesteps or config.n_episodes, (path.name, method)


def test_training_imports_rl_zoo3_only_when_needed(tmp_path):
    """A run of plain numbers and no config callback starts without rl-zoo3 (optuna, matplotlib)."""
    code = (
        "import sys; from sb3_erp.experiments.config import load_config; "
        "from sb3_erp.experiments.run import model_kwargs, _user_callbacks; "
        f"c = load_config({str(tiny_config(tmp_path))!r}, 'erp-bpnn'); model_kwargs(c); _user_callbacks(c); "
        "print(sorted(m for m in ('rl_zoo3', 'optuna', 'matplotlib') if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "[]", result.stdout + result.stderr


def test_schedule_strings_and_config_callbacks_are_built_as_rl_zoo3_builds_them(tmp_path):
    """rl-zoo3's parsers are imported only when needed, and still used: a "lin_" schedule string
    becomes its linear schedule, a ``callback`` entry becomes that callback, called at every step."""
    from sb3_erp.experiments.run import model_kwargs, train

    config = load_config(tiny_config(tmp_path), "erp-bpnn", {"learning_rate": "lin_3e-4", "clip_range": 0.2})
    kwargs = model_kwargs(config)
    assert kwargs["learning_rate"](0.5) == pytest.approx(1.5e-4) and kwargs["clip_range"] == 0.2
    plain = load_config(tiny_config(tmp_path), "erp-bpnn")
    assert model_kwargs(plain)["learning_rate"] == plain.learning_rate
    overrides = {
        "callback": [
            {"stable_baselines3.common.callbacks.CheckpointCallback": {"save_freq": 100, "save_path": str(tmp_path / "zoo")}}
        ]
    }
    model, stopped = train(load_config(tiny_config(tmp_path), "erp-bpnn", overrides), tmp_path / "run")
    assert stopped is None and model.lr_schedule(1.0) == plain.learning_rate
    assert len(list((tmp_path / "zoo").glob("*.zip"))) == model.num_timesteps // 200  # every 100 calls of 2 envs


values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.lists(st.one_of(st.text(max_size=8), st.integers()), max_size=4),
    st.dictionaries(st.text(max_size=6), st.integers(), max_size=3),
)
keys = st.one_of(st.sampled_from(sorted(TrainConfig.__dataclass_fields__)), st.text(max_size=12), st.integers())


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.dictionaries(keys, values, max_size=8), values))
def test_config_loader_fuzz_raises_only_config_errors(raw):
    try:
        config = validate(raw, where="fuzz")
    except ConfigError:
        return
    assert isinstance(config, TrainConfig)


# --- bad environments ---------------------------------------------------------------------


class _NanRewardEnv(gym.Env):
    observation_space = gym.spaces.Box(-np.inf, np.inf, (16,), dtype=np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), dtype=np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(16, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(16, np.float32), (np.inf if self.t == 7 else 0.0), False, self.t >= 50, {}


def test_nan_or_inf_from_an_env_stops_at_that_step():
    model = MultiTaskPPO(
        "BPNNPolicy",
        [make_reacher_tasks(n_envs=2)[0], DummyVecEnv([_NanRewardEnv] * 2)],
        n_steps=50,
        batch_size=50,
        jumpstart_iterations=1,
    )
    with pytest.raises(ValueError, match=r"task .task1.: found inf in rewards"):
        model.learn(10_000)
    # Task 0's jumpstart iteration, then six good steps of task 1: the seventh raises.
    assert model.num_timesteps == 100 + 2 * 6


def test_unsupported_spaces_are_rejected_naming_the_task():
    from tests.test_task_sets import ImageEnv, ToyEnv

    images = make_vec_env(ImageEnv, n_envs=2)
    with pytest.raises(TypeError, match=r"task 1 \(ImageEnv\): image observations"):
        MultiTaskPPO("BPNNPolicy", [make_reacher_tasks(n_envs=2)[0], images], task_names=["arm", "ImageEnv"], n_steps=50)
    dict_actions = make_vec_env(ToyEnv, n_envs=2, env_kwargs={"action_space": "dict"})
    with pytest.raises(TypeError, match=r"task 0 \(toy\): action space Dict"):
        MultiTaskPPO("BPNNPolicy", [dict_actions], task_names=["toy"], n_steps=50)


def test_a_run_uses_the_threads_its_config_gives(tmp_path, monkeypatch):
    import torch as th

    from sb3_erp.experiments import run as run_module
    from sb3_erp.mt_ppo import MultiTaskPPO

    seen = []
    original = MultiTaskPPO.learn

    def learn(self, *args, **kwargs):
        seen.append(th.get_num_threads())
        return original(self, *args, **kwargs)

    monkeypatch.setattr(MultiTaskPPO, "learn", learn)
    before = th.get_num_threads()
    try:
        for threads in (2, 1):
            config = load_config(tiny_config(tmp_path, threads=threads, n_episodes=8), "erp-bpnn")
            run_module.train(config, tmp_path / f"run{threads}")
    finally:
        th.set_num_threads(before)
    assert seen == [2, 1]
    with pytest.raises(ConfigError, match="threads must be at least 1"):
        validate({"envs": ["CartPole-v1"], "n_timesteps": 100, "threads": 0})
