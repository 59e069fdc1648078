"""The library alone: in a venv with only torch, SB3 and gymnasium (and sb3-erp installed with
--no-deps), both algorithms train on gymnasium's own tasks, save, load and predict, and nothing
of MuJoCo or of the harness's dependencies is imported."""

import sys
import tempfile
from pathlib import Path

import numpy as np

from sb3_erp import MTPPO, MultiTaskPPO, RandomTaskCallback
from sb3_erp.mt_ppo import MultiTaskPPOBase

TASKS = ["CartPole-v1", "Acrobot-v1"]
for build in (
    lambda: MultiTaskPPO("BPNNPolicy", TASKS, n_envs=2, n_steps=64, batch_size=64, jumpstart_iterations=1, seed=0),
    lambda: MTPPO("SharedMlpPolicy", TASKS, n_envs=2, n_steps=64, batch_size=64, seed=0),
):
    model = build()
    model.learn(2000, callback=RandomTaskCallback())
    assert len(model.history) >= 3 and model.num_timesteps >= 2000
    with tempfile.TemporaryDirectory() as tmp:
        model.save(Path(tmp) / "model.zip")
        loaded = MultiTaskPPOBase.load(Path(tmp) / "model.zip")
    assert type(loaded) is type(model)
    obs = model.task_raw_env(1).reset()
    np.testing.assert_array_equal(
        loaded.predict(obs, task="Acrobot-v1", deterministic=True)[0], model.predict(obs, task=1, deterministic=True)[0]
    )
absent = ("mujoco", "rl_zoo3", "optuna", "rliable", "pandas", "statsmodels", "matplotlib", "moviepy", "imageio", "tensorboard")
imported = [name for name in absent if name in sys.modules]
assert not imported, f"the library imported {imported}"
print("the library trains, saves and loads with torch, SB3 and gymnasium alone")
