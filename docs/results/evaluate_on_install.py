"""Evaluate finished MT10 runs on the Meta-World install this runs in (metaworld's own envs, one
mean-action episode per goal) and write the result beside each run's record as
``metaworld_eval_each_goal_mujoco-<version>.json``.

    # in an install of TOPPO's simulator (metaworld 3.0.0, mujoco 3.7.0, gymnasium 1.2.3):
    MUJOCO_GL=egl python docs/results/evaluate_on_install.py RUN:RECORD [RUN:RECORD ...]

``RUN`` is a run folder with ``final_model.zip``, ``RECORD`` the committed record of that run;
a record that has the file already is skipped. ``docs/results/protocol_pairs.py`` sets the
results beside the same policies' ``metaworld_eval_each_goal.json`` from sb3-erp's own install.
"""

from __future__ import annotations

import json
import sys
import time
from importlib.metadata import version
from pathlib import Path

import threadpoolctl
import torch as th

from sb3_erp.envs.metaworld import evaluate_success
from sb3_erp.mt_ppo import MultiTaskPPOBase

PACKAGES = ("metaworld", "mujoco", "gymnasium", "numpy", "torch", "stable-baselines3")


def main(pairs: list[str]) -> None:
    th.set_num_threads(1)  # as the runs and sb3-erp metaworld evaluate
    threadpoolctl.threadpool_limits(1)
    for pair in pairs:
        run, record = (Path(p) for p in pair.split(":"))
        out = record / f"metaworld_eval_each_goal_mujoco-{version('mujoco')}.json"
        if out.is_file():
            continue
        start = time.time()
        model = MultiTaskPPOBase.load(run / "final_model.zip")
        result = evaluate_success(model, n_episodes=50, n_envs=10, goals="each", fast=False)
        result.update(goals="each", fast=False, timesteps=model.num_timesteps, versions={p: version(p) for p in PACKAGES})
        out.write_text(json.dumps(result, indent=2))
        print(f"{run}: {100 * result['mean_success']:.1f}% in {time.time() - start:.0f} s", flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 2 or any(":" not in a for a in sys.argv[1:]):
        raise SystemExit(__doc__)
    main(sys.argv[1:])
