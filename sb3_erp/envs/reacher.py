"""An n-link planar MuJoCo reacher, generalising gymnasium's ``Reacher-v5`` to any number of links.

The MJCF is generated from a handful of parameters (:func:`reacher_mjcf`) so the 2-, 3- and 4-DoF
arms of the paper come from one description. With ``n_links=2`` and the defaults, the model is
gymnasium's ``reacher.xml`` and the environment reproduces ``Reacher-v5`` exactly (same seed and
actions give the same observations, rewards and infos; ``tests/test_envs.py`` checks this).

Design choices for the 3- and 4-DoF arms (the paper does not give them):

* **Equal reach.** Every arm has the same total length ``arm_length`` (0.2 m, as Reacher-v5's two
  0.1 m links) split into ``n_links`` equal links, plus the same 0.01 m fingertip offset, so every
  goal in the disc of radius 0.2 m is reachable by every arm.
* **Joints.** The base joint is unlimited and every other joint is limited to +-3.0 rad, as in
  Reacher-v5. Every joint keeps Reacher-v5's armature (1) and damping (1): the armature dominates
  the links' own inertia, so each joint responds to torque the same way whatever the arm.
* **Actuators.** One motor per joint with Reacher-v5's gear (200) and control range [-1, 1], so the
  control cost ``sum(a^2)`` is on the same scale for every arm.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.spaces import Box

from sb3_erp.envs.reacher_layout import reacher_observation_layout

DEFAULT_CAMERA_CONFIG: dict[str, float] = {"trackbodyid": 0}
#: A top-down view of the arena, used for the documentation figures.
TOP_DOWN_CAMERA_CONFIG: dict[str, Any] = {
    "distance": 0.75,
    "elevation": -90.0,
    "azimuth": 90.0,
    "lookat": np.array([0.0, 0.0, 0.0]),
}


def _fmt(x: float) -> str:
    return f"{x:.10g}"


#: Radius of the disc Reacher-v5 draws its goals from (every arm reaches it).
GOAL_RADIUS = 0.2


def sample_goal(rng: np.random.Generator) -> np.ndarray:
    """A goal drawn as Reacher-v5 draws it: uniform in the square, until inside the disc.

    :param rng: the generator to draw from (the env's ``np_random``).
    """
    while True:
        goal = rng.uniform(low=-GOAL_RADIUS, high=GOAL_RADIUS, size=2)
        if np.linalg.norm(goal) < GOAL_RADIUS:
            return goal


def single_goal(seed: int) -> tuple[float, float]:
    """The "single goal" protocol's target for ``seed``: one draw of Reacher-v5's goal
    distribution from a generator seeded with ``seed`` (gymnasium's seeding), kept for the run.

    :param seed: the run's seed.
    """
    from gymnasium.utils import seeding

    x, y = sample_goal(seeding.np_random(seed)[0])
    return float(x), float(y)


def check_goal(goal: Any) -> np.ndarray | None:
    """``goal`` as a float array of two, or ``None``; a clear error if it is not a reachable (x, y).

    :param goal: ``None`` (a new goal every episode) or a fixed ``(x, y)`` in metres.
    """
    if goal is None:
        return None
    try:
        array = np.asarray(goal, dtype=np.float64)
    except (TypeError, ValueError):
        array = None
    if array is None or array.shape != (2,) or not np.all(np.isfinite(array)):
        raise ValueError(f"goal must be None or a pair (x, y) of finite numbers, got {goal!r}")
    if np.linalg.norm(array) >= GOAL_RADIUS:
        raise ValueError(f"goal {tuple(array.tolist())} is not inside the reachable disc of radius {GOAL_RADIUS} m")
    return array


def reacher_mjcf(
    n_links: int,
    arm_length: float = 0.2,
    fingertip_offset: float = 0.01,
    joint_range: float = 3.0,
    gear: float = 200.0,
) -> str:
    """Build the MJCF of a planar reacher with ``n_links`` hinge joints.

    :param n_links: number of links (and hinge joints, and actuators); at least 1.
    :param arm_length: total length of the links in metres, shared by every arm so reach is equal.
    :param fingertip_offset: distance of the fingertip beyond the end of the last link.
    :param joint_range: symmetric limit in radians of every joint but the (unlimited) base joint.
    :param gear: actuator gear of every motor.
    :return: the MJCF document as a string.
    """
    if n_links < 1:
        raise ValueError(f"n_links must be >= 1, got {n_links}")
    link = arm_length / n_links

    def body(i: int, indent: str) -> str:
        pos = "0 0 .01" if i == 0 else f"{_fmt(link)} 0 0"
        joint_limits = 'limited="false"' if i == 0 else f'limited="true" range="-{_fmt(joint_range)} {_fmt(joint_range)}"'
        inner = (
            body(i + 1, indent + "\t")
            if i + 1 < n_links
            else (
                f'{indent}\t<body name="fingertip" pos="{_fmt(link + fingertip_offset)} 0 0">\n'
                f'{indent}\t\t<geom contype="0" name="fingertip" pos="0 0 0" rgba="0.0 0.8 0.6 1" size=".01" type="sphere"/>\n'
                f"{indent}\t</body>\n"
            )
        )
        return (
            f'{indent}<body name="body{i}" pos="{pos}">\n'
            f'{indent}\t<joint axis="0 0 1" {joint_limits} name="joint{i}" pos="0 0 0" type="hinge"/>\n'
            f'{indent}\t<geom fromto="0 0 0 {_fmt(link)} 0 0" name="link{i}" rgba="0.0 0.4 0.6 1" size=".01" type="capsule"/>\n'
            f"{inner}"
            f"{indent}</body>\n"
        )

    motors = "".join(
        f'\t\t<motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="{_fmt(gear)}" joint="joint{i}"/>\n' for i in range(n_links)
    )
    return f"""<mujoco model="reacher{n_links}">
\t<compiler angle="radian" inertiafromgeom="true"/>
\t<default>
\t\t<joint armature="1" damping="1" limited="true"/>
\t\t<geom contype="0" friction="1 0.1 0.1" rgba="0.7 0.7 0 1"/>
\t</default>
\t<option gravity="0 0 -9.81" integrator="RK4" timestep="0.01"/>
\t<worldbody>
\t\t<geom conaffinity="0" contype="0" name="ground" pos="0 0 0" rgba="0.9 0.9 0.9 1" size="1 1 10" type="plane"/>
\t\t<geom conaffinity="0" fromto="-.3 -.3 .01 .3 -.3 .01" name="sideS" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
\t\t<geom conaffinity="0" fromto=" .3 -.3 .01 .3  .3 .01" name="sideE" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
\t\t<geom conaffinity="0" fromto="-.3  .3 .01 .3  .3 .01" name="sideN" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
\t\t<geom conaffinity="0" fromto="-.3 -.3 .01 -.3 .3 .01" name="sideW" rgba="0.9 0.4 0.6 1" size=".02" type="capsule"/>
\t\t<geom conaffinity="0" contype="0" fromto="0 0 0 0 0 0.02" name="root" rgba="0.9 0.4 0.6 1" size=".011" type="cylinder"/>
{body(0, chr(9) * 2)}\t\t<body name="target" pos=".1 -.1 .01">
\t\t\t<joint armature="0" axis="1 0 0" damping="0" limited="true" name="target_x" pos="0 0 0" range="-.27 .27" ref=".1" stiffness="0" type="slide"/>
\t\t\t<joint armature="0" axis="0 1 0" damping="0" limited="true" name="target_y" pos="0 0 0" range="-.27 .27" ref="-.1" stiffness="0" type="slide"/>
\t\t\t<geom conaffinity="0" contype="0" name="target" pos="0 0 0" rgba="0.9 0.2 0.2 1" size=".009" type="sphere"/>
\t\t</body>
\t</worldbody>
\t<actuator>
{motors}\t</actuator>
</mujoco>
"""


def _mjcf_file(xml: str) -> str:
    """Write ``xml`` to a content-addressed cache file (MujocoEnv loads models from paths)."""
    cache = Path(os.environ.get("SB3_ERP_CACHE", Path(tempfile.gettempdir()) / "sb3_erp_mjcf"))
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"reacher_{hashlib.sha256(xml.encode()).hexdigest()[:16]}.xml"
    if not path.exists():
        # Written then renamed, so parallel processes never read a half-written file.
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(xml)
        os.replace(tmp, path)
    return str(path)


class NLinkReacherEnv(MujocoEnv, utils.EzPickle):
    """Planar reacher with ``n_links`` hinge joints; ``Reacher-v5`` when ``n_links=2``.

    Observation (``3 * n_links + 4`` values, laid out as :func:`reacher_observation_layout`):
    ``cos(q)``, ``sin(q)``, target xy, joint velocities, fingertip - target xy.
    Reward: ``-||p_fingertip - p_target||_2 - sum(a^2)``. ``info`` carries ``reward_dist``,
    ``reward_ctrl``, ``fingertip`` (xy), ``target`` (xy), ``distance`` (fingertip to target, m) and
    ``path_deviation`` (fingertip path length since reset minus the straight line from its start to
    the target, m: the paper's deviation metric once the episode ends). The episode never terminates; the
    registered ids truncate it at 50 steps.

    :param n_links: number of links and actuated joints.
    :param arm_length: total length of the links (equal across arms, so reach is equal).
    :param joint_range: limit of every non-base joint, in radians.
    :param gear: actuator gear.
    :param frame_skip: MuJoCo steps per environment step (Reacher-v5: 2).
    :param default_camera_config: camera configuration for rendering.
    :param reward_dist_weight: weight of the distance term.
    :param reward_control_weight: weight of the control term.
    :param goal: ``None`` (Reacher-v5: a new goal drawn at every reset) or a fixed ``(x, y)``
        target, inside the disc of radius 0.2 m, used at every reset; the reset's other draws
        (initial joint angles and velocities) are made as usual, the goal draw is skipped.
    :param kwargs: forwarded to :class:`gymnasium.envs.mujoco.MujocoEnv` (``render_mode``, ``width``...).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}

    def __init__(
        self,
        n_links: int = 2,
        arm_length: float = 0.2,
        joint_range: float = 3.0,
        gear: float = 200.0,
        frame_skip: int = 2,
        default_camera_config: dict[str, Any] | None = None,
        reward_dist_weight: float = 1.0,
        reward_control_weight: float = 1.0,
        goal: Any = None,
        **kwargs: Any,
    ) -> None:
        utils.EzPickle.__init__(
            self,
            n_links,
            arm_length,
            joint_range,
            gear,
            frame_skip,
            default_camera_config,
            reward_dist_weight,
            reward_control_weight,
            goal,
            **kwargs,
        )
        self.n_links = n_links
        self.fixed_goal = check_goal(goal)
        self.observation_layout = reacher_observation_layout(n_links)
        self._reward_dist_weight = reward_dist_weight
        self._reward_control_weight = reward_control_weight
        obs_dim = sum(self.observation_layout.values())
        MujocoEnv.__init__(
            self,
            _mjcf_file(reacher_mjcf(n_links, arm_length=arm_length, joint_range=joint_range, gear=gear)),
            frame_skip,
            observation_space=Box(low=-np.inf, high=np.inf, shape=(obs_dim,), dtype=np.float64),
            default_camera_config=DEFAULT_CAMERA_CONFIG if default_camera_config is None else default_camera_config,
            **kwargs,
        )
        self.metadata = {**type(self).metadata, "render_fps": int(np.round(1.0 / self.dt))}
        self._fingertip = self.data.body("fingertip")
        self._target = self.data.body("target")
        self._previous_fingertip = self._fingertip.xpos[:2].copy()
        self._path_length = 0.0
        self._straight_line = 0.0

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.do_simulation(action, self.frame_skip)
        observation = self._get_obs()
        fingertip, target = self._fingertip.xpos[:2].copy(), self._target.xpos[:2].copy()
        distance = np.linalg.norm(self._fingertip.xpos - self._target.xpos)
        reward_dist = -distance * self._reward_dist_weight
        reward_ctrl = -np.square(action).sum() * self._reward_control_weight
        self._path_length += np.linalg.norm(fingertip - self._previous_fingertip)
        self._previous_fingertip = fingertip
        info = {
            "reward_dist": reward_dist,
            "reward_ctrl": reward_ctrl,
            "fingertip": fingertip,
            "target": target,
            "distance": distance,
            # The paper's deviation from the shortest path: path length so far minus the straight
            # line from the episode's first fingertip position to the goal.
            "path_deviation": self._path_length - self._straight_line,
        }
        if self.render_mode == "human":
            self.render()
        return observation, reward_dist + reward_ctrl, False, False, info

    def reset_model(self) -> np.ndarray:
        # Same draws in the same order as Reacher-v5, so n_links=2 reproduces it seed for seed.
        qpos = self.np_random.uniform(low=-0.1, high=0.1, size=self.model.nq) + self.init_qpos
        self.goal = sample_goal(self.np_random) if self.fixed_goal is None else self.fixed_goal.copy()
        qpos[-2:] = self.goal
        qvel = self.init_qvel + self.np_random.uniform(low=-0.005, high=0.005, size=self.model.nv)
        qvel[-2:] = 0
        self.set_state(qpos, qvel)
        return self._get_obs()

    def _get_obs(self) -> np.ndarray:
        n = self.n_links
        theta = self.data.qpos[:n]
        return np.concatenate(
            [
                np.cos(theta),
                np.sin(theta),
                self.data.qpos[n:],
                self.data.qvel[:n],
                (self._fingertip.xpos - self._target.xpos)[:2],
            ]
        )

    def _get_reset_info(self) -> dict[str, Any]:
        # Called by MujocoEnv.reset after reset_model: the episode's start for the path metrics.
        fingertip, target = self._fingertip.xpos[:2].copy(), self._target.xpos[:2].copy()
        self._previous_fingertip = fingertip
        self._path_length = 0.0
        self._straight_line = float(np.linalg.norm(target - fingertip))
        return {"fingertip": fingertip, "target": target}
