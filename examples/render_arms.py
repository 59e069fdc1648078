"""Render the 2-, 3- and 4-DoF reachers side by side, like the paper's Figure 1.

MUJOCO_GL=egl python examples/render_arms.py --out docs/figures/reacher_arms.png
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mujoco
import numpy as np

from sb3_erp.envs import REACHER_DOFS, reacher_id
from sb3_erp.envs.reacher import TOP_DOWN_CAMERA_CONFIG


def render_arm(dof: int, seed: int, size: int) -> np.ndarray:
    env = gym.make(
        reacher_id(dof), render_mode="rgb_array", width=size, height=size, default_camera_config=TOP_DOWN_CAMERA_CONFIG
    )
    env.reset(seed=seed)
    # A bent pose shows every link; the target stays where reset put it.
    data = env.unwrapped.data
    data.qpos[:dof] = np.linspace(0.6, -0.4, dof)
    mujoco.mj_forward(env.unwrapped.model, data)
    frame = env.render()
    env.close()
    return frame


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/figures/reacher_arms.png")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--size", type=int, default=320)
    args = parser.parse_args()
    fig, axes = plt.subplots(1, len(REACHER_DOFS), figsize=(3.2 * len(REACHER_DOFS), 3.4))
    for ax, dof, letter in zip(axes, REACHER_DOFS, "abc"):
        ax.imshow(render_arm(dof, args.seed, args.size))
        ax.set_title(f"({letter}) {dof}-DoF reacher")
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
