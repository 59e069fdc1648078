"""sb3-erp record: videos of a run's policies, per task."""

import imageio.v2 as imageio
import numpy as np
import pytest
import yaml

from sb3_erp.experiments.cli import main
from tests.test_reliability import tiny_config

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness


def _frames(path):
    return [np.asarray(f)[..., :3].astype(int) for f in imageio.mimread(path)]


def _check(paths, names):
    assert [p.name for p in paths] == [f"{n}_final.gif" for n in names]
    clips = [_frames(p) for p in paths]
    for frames in clips:
        assert len(frames) > 10
        assert max(np.abs(frame - frames[0]).mean() for frame in frames) > 0.1, "the picture moves"
    assert np.abs(clips[0][5] - clips[1][5]).mean() > 0.1, "tasks differ"


@pytest.fixture(scope="module")
def reacher_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec")
    assert main(["train", "--config", str(tiny_config(root)), "--out", str(root / "run"), "--no-progress"]) == 0
    return root / "run"


def test_record_the_reachers(reacher_run, tmp_path):
    from sb3_erp.experiments.video import record

    paths = record(reacher_run, episodes=1, fmt="gif", out=tmp_path)
    _check(paths, ["Reacher2DoF-v0", "Reacher3DoF-v0", "Reacher4DoF-v0"])
    together = record(reacher_run, episodes=1, fmt="gif", out=tmp_path, together=True, size=64)
    frames = _frames(together[0])
    assert together[0].name == "final_all.gif" and frames[0].shape == (64, 3 * 64, 3)
    mp4 = record(reacher_run, task="Reacher3DoF-v0", model="best", episodes=1, fmt="mp4", out=tmp_path)
    assert [p.name for p in mp4] == ["Reacher3DoF-v0_best.mp4"] and mp4[0].stat().st_size > 1000


def test_record_a_non_reacher_task_set(tmp_path):
    from sb3_erp.experiments.video import record

    base = yaml.safe_load(open("hyperparams/inverted_pendulums.yml"))["erp-bpnn"]
    small = {**base, "n_envs": 2, "n_steps": 32, "batch_size": 32, "n_timesteps": 2000, "jumpstart_iterations": 2, "window": 2}
    (tmp_path / "c.yml").write_text(yaml.safe_dump({"erp-bpnn": small}))
    assert main(["train", "--config", str(tmp_path / "c.yml"), "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    paths = record(tmp_path / "run", episodes=2, fmt="gif", out=tmp_path / "videos")
    _check(paths, ["InvertedPendulum-v5", "InvertedDoublePendulum-v5"])


def test_record_errors(reacher_run, capsys):
    assert main(["record", str(reacher_run), "--task", "Reacher9DoF-v0"]) == 2
    assert "no task 'Reacher9DoF-v0'" in capsys.readouterr().err
