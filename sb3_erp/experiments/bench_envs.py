"""``sb3-erp bench-envs``: steps per second of Meta-World tasks on ``MetaWorldVecEnv`` and on metaworld's own envs.

Per task: ``make_metaworld_tasks([task], n_envs)`` with ``fast=False`` (metaworld's own envs in
a VecEnv) and with the default ``MetaWorldVecEnv``, stepped with the same uniform random actions
in alternating rounds (so that drift on a shared machine hits both), in microseconds per copy
and step (resets included, as in training); and the physics floor, measured on one copy's own
model and data: ``mj_step`` for the env's ``frame_skip`` substeps, then with the ``mj_forward``
every metaworld step also runs, timed on a copy of that state after each round (medians over the
rounds, as the speeds: one timing on a shared VM moves by up to 2x); and the speed-up a copy-step
with no Python at all would give: metaworld's time over that physics plus the step's share of a
reset's (50 hand-settling steps an episode). The last line is JSON.
"""

from __future__ import annotations

import json
import statistics
import time
import types
from collections.abc import Sequence
from typing import Any

import numpy as np


def _per_step(venv: Any, actions: np.ndarray) -> float:
    start = time.perf_counter()
    for batch in actions:
        venv.step(batch)
    return (time.perf_counter() - start) / actions.shape[0] / venv.num_envs * 1e6


def _physics(env: Any, steps: int) -> tuple[float, float]:
    import mujoco

    model, data, skip = env.model, env.data, env.frame_skip
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data, nstep=skip)
    step_only = (time.perf_counter() - start) / steps * 1e6
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data, nstep=skip)
        mujoco.mj_forward(model, data)
    return step_only, (time.perf_counter() - start) / steps * 1e6


def _copy_of(env: Any) -> Any:
    import copy

    import mujoco

    data = copy.copy(env.data)
    mujoco.mj_forward(env.model, data)
    return types.SimpleNamespace(model=env.model, data=data, frame_skip=env.frame_skip)


def env_speeds(
    tasks: str | Sequence[str] = "MT10", n_envs: int = 8, steps: int = 1000, rounds: int = 5, seed: int = 0
) -> list[dict[str, Any]]:
    """One row per task: microseconds per copy-step on metaworld's own envs and on
    ``MetaWorldVecEnv`` (medians over ``rounds`` alternating rounds), their ratio and the physics floor.

    :param tasks: a Meta-World benchmark or task names (``task_names``).
    :param n_envs: copies per task (``make_metaworld_tasks``'s ``n_envs``).
    :param steps: steps of every copy per round (1,000: two 500-step episodes).
    :param rounds: alternating timed rounds of each side.
    :param seed: seed of the copies and the actions.
    """
    from sb3_erp.envs.metaworld import make_metaworld_tasks, task_names

    rows = []
    for name in task_names(tasks):
        own = make_metaworld_tasks([name], n_envs=n_envs, seed=seed, fast=False)[0]
        fast = make_metaworld_tasks([name], n_envs=n_envs, seed=seed)[0]
        if type(fast).__name__ != "MetaWorldVecEnv":
            raise RuntimeError(f"{name} does not run on MetaWorldVecEnv")
        actions = np.random.default_rng(seed).uniform(-1, 1, (steps, n_envs, 4)).astype(np.float32)
        times: dict[str, list[float]] = {"metaworld": [], "fast": [], "physics": [], "physics_forward": []}
        for venv in (own, fast):
            venv.reset()
            _per_step(venv, actions[: steps // 10])  # warm-up
        for _ in range(rounds):
            times["metaworld"].append(_per_step(own, actions))
            times["fast"].append(_per_step(fast, actions))
            # On a copy of a copy's state, so that the timed rounds step what they would have.
            for key, value in zip(("physics", "physics_forward"), _physics(_copy_of(fast.envs[0]), steps)):
                times[key].append(value)
        own.close()
        fast.close()
        reference, ours = statistics.median(times["metaworld"]), statistics.median(times["fast"])
        physics, physics_forward = statistics.median(times["physics"]), statistics.median(times["physics_forward"])
        # With no Python at all a copy-step would still cost its physics and its share of a
        # reset's: one _reset_hand of 50 steps (mj_step only) per episode.
        episode = fast.envs[0].max_path_length
        floor = physics_forward + physics * 50 / episode
        rows.append(
            {
                "task": name,
                "metaworld_us": round(reference, 1),
                "fast_us": round(ours, 1),
                "speedup": round(reference / ours, 2),
                "physics_us": round(physics, 1),
                "physics_forward_us": round(physics_forward, 1),
                "fast_over_physics": round(ours / physics_forward, 2),
                "floor_us": round(floor, 1),
                "speedup_bound": round(reference / floor, 2),
            }
        )
    return rows


def format_speeds(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table, the geometric mean of the speed-ups last."""
    lines = [
        "| task | metaworld (us) | MetaWorldVecEnv (us) | speed-up | physics: mj_step (us) | + mj_forward (us) "
        "| MetaWorldVecEnv / (mj_step + mj_forward) | speed-up with no Python |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['metaworld_us']:.0f} | {r['fast_us']:.0f} | {r['speedup']:.2f} | "
            f"{r['physics_us']:.0f} | {r['physics_forward_us']:.0f} | {r['fast_over_physics']:.2f} | "
            f"{r['speedup_bound']:.2f} |"
        )
    geo = float(np.exp(np.mean(np.log([r["speedup"] for r in rows]))))
    bound = float(np.exp(np.mean(np.log([r["speedup_bound"] for r in rows]))))
    lines.append(f"| geometric mean | | | {geo:.2f} | | | | {bound:.2f} |")
    return "\n".join(lines) + "\n"


def main(tasks: str | Sequence[str] = "MT10", n_envs: int = 8, steps: int = 1000, rounds: int = 5) -> int:
    """``sb3-erp bench-envs``: print the table, then the figures as JSON."""
    rows = env_speeds(tasks, n_envs=n_envs, steps=steps, rounds=rounds)
    print(format_speeds(rows), end="")
    geo = float(np.exp(np.mean(np.log([r["speedup"] for r in rows]))))
    bound = float(np.exp(np.mean(np.log([r["speedup_bound"] for r in rows]))))
    summary = {"geometric_mean_speedup": round(geo, 2), "min_speedup": min(r["speedup"] for r in rows)}
    print(json.dumps({"rows": rows, **summary, "geometric_mean_speedup_bound": round(bound, 2)}))
    return 0
