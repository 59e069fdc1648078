"""Machine speed probe: MuJoCo physics alone, the floor of an iteration.

    python benchmarks/physics_probe.py

Steps the 8 ``MjData`` copies of each reacher arm (2 RK4 substeps a step, random controls) in a
bare loop, 200 steps, and prints the fastest of 10 repeats in microseconds per 8-env step, and
the physics time of one paper iteration (100 steps of each arm), the last line as JSON. This VM's
speed changes by tens of percent within minutes: take this probe beside any absolute timing.
"""

from __future__ import annotations

import json
import time

import mujoco
import numpy as np

from sb3_erp.envs import REACHER_LAYOUT
from sb3_erp.envs.vec_reacher import ReacherVecEnv


def probe(dofs: tuple[int, ...] = (2, 3, 4), n_envs: int = 8, steps: int = 200, repeats: int = 10) -> dict[int, float]:
    """Microseconds per vectorised step of each arm's physics (the fastest of ``repeats``)."""
    result = {}
    for dof in dofs:
        env = ReacherVecEnv(dof, n_envs, REACHER_LAYOUT)
        env.reset()
        actions = np.random.default_rng(0).uniform(-1, 1, (steps, n_envs, dof))
        best = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            for step_actions in actions:
                for data, action in zip(env.datas, step_actions):
                    data.ctrl[:] = action
                    mujoco.mj_step(env.model, data, nstep=env.frame_skip)
            best = min(best, (time.perf_counter() - start) / steps * 1e6)
        result[dof] = best
    return result


if __name__ == "__main__":
    us = probe()
    for dof, value in us.items():
        print(f"{dof}-DoF: {value:6.1f} us per 8-env step")
    per_iteration_ms = sum(us.values()) * 100 / 1000  # 100 steps of each arm
    print(json.dumps({"time": time.strftime("%H:%M:%S"), "us_per_step": us, "physics_ms_per_iteration": per_iteration_ms}))
