"""What final Meta-World policies do on one task: the parts of its reward and its object's path.

For each run folder (with ``final_model.zip``), EPISODES episodes of TASK on metaworld's own env
(the mean action, as Meta-World's evaluation; seeds 10**6 + episode, away from training's), and
per run the means over episodes of what every v3 task's ``info`` reports: success (at any step),
the share of steps with the gripper within 3 cm of the object (``near_object``), the object's
distance to its target after the first step, at its closest and at the end (``obj_to_target``, metres),
and the mean per-step reaching/caging and in-place terms of the v2 reward (each in [0, 1]).
Prints a Markdown table.

    python docs/results/task_behaviour.py RUN [RUN ...] [--task drawer-open-v3] [--episodes 10]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch as th

from sb3_erp.envs.metaworld import make_metaworld_env
from sb3_erp.mt_ppo.base import MultiTaskPPOBase

COLUMNS = [
    "run",
    "episodes",
    "success (%)",
    "steps near the object (%)",
    "object to target: first step, closest, end (m)",
    "caging term",
    "in-place term",
]


def episode(model: MultiTaskPPOBase, task: str, seed: int) -> dict[str, float]:
    """One mean-action episode of ``task``: what its ``info`` reports, summarised.

    :param model: the trained model.
    :param task: the Meta-World task's name.
    :param seed: the env's seed.
    """
    env = make_metaworld_env(task, seed=seed)
    obs, _ = env.reset(seed=seed)
    infos = []
    done = False
    while not done:
        action, _ = model.predict(obs[None], task=task, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action[0])
        infos.append(info)
        done = terminated or truncated
    env.close()
    distance = [float(i["obj_to_target"]) for i in infos]
    return {
        "success": float(max(i["success"] for i in infos)),
        "near": float(np.mean([i["near_object"] for i in infos])),
        "start": distance[0],
        "closest": min(distance),
        "end": distance[-1],
        "caging": float(np.mean([i["grasp_reward"] for i in infos])),
        "in_place": float(np.mean([i["in_place_reward"] for i in infos])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders with final_model.zip")
    parser.add_argument("--task", default="drawer-open-v3")
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    th.set_num_threads(1)
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for run in args.runs:
        model = MultiTaskPPOBase.load(run / "final_model.zip")
        rows = [episode(model, args.task, 10**6 + k) for k in range(args.episodes)]
        mean = {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}
        name = f"{run.parent.name} s{run.name.removeprefix('seed')}"
        distances = f"{mean['start']:.3f}, {mean['closest']:.3f}, {mean['end']:.3f}"
        shares = [f"{100 * mean['success']:.0f}", f"{100 * mean['near']:.0f}"]
        terms = [f"{mean['caging']:.2f}", f"{mean['in_place']:.2f}"]
        print("| " + " | ".join([name, str(args.episodes), *shares, distances, *terms]) + " |", flush=True)


if __name__ == "__main__":
    main()
