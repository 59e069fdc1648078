"""Batched rewards (reward function v2) and object rows of the MT10 tasks.

Once the step's Python is gone, a task's reward (a dozen numpy calls on 3-vectors and numbers)
is most of what a copy-step spends beyond its physics. Here each task's ``compute_reward`` and
``evaluate_state`` (and its ``_get_pos_objects`` / ``_get_quat_objects``) run for all copies at
once: the 3-vector arithmetic on ``(n, 3)`` arrays, with the same elementwise operations in the
same order; the scalar chains value by value on Python floats through the exact scalar
equivalents of :mod:`sb3_erp.envs.metaworld_equivalents` (for eight copies a loop of float
operations costs a fraction of the numpy calls that would batch it); and every value's type as
metaworld's (a Python float, a numpy float64, the float32 gripper term, the int 0 of
``hamacher_product``). Every reward and info entry equals metaworld's, value and type (the
equality tests compare both). What these functions are not written for (a copy without a goal,
a division by zero numpy would pass) goes to each copy's own ``evaluate_state``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sb3_erp.envs.metaworld_batched import BatchedReward, ObjectRows, dot_sums_in_order, norm3, row_norms
from sb3_erp.envs.metaworld_equivalents import replacements


class _PerCopy(Exception):
    """A case the batched reward is not written for: each copy's own code gives the result."""


def _rows(envs: Sequence[Any], name: str) -> np.ndarray:
    return np.array([getattr(env, name) for env in envs])


def _tcp(envs: Sequence[Any]) -> np.ndarray:
    # tcp_center: (right finger + left finger) / 2.0
    views = [env._fast_views for env in envs]
    return (np.array([v.finger_xpos[0] for v in views]) + np.array([v.finger_xpos[1] for v in views])) / 2.0


def _targets(envs: Sequence[Any]) -> np.ndarray:
    if any(env._target_pos is None for env in envs):
        raise _PerCopy
    return _rows(envs, "_target_pos")


def tolerances(x: Any, bounds: tuple[Any, Any], margin: Any, sigmoid: str) -> list[Any]:
    """``reward_utils.tolerance(x[i], bounds=bounds, margin=margin[i], sigmoid=sigmoid)`` for
    each ``i``, by the exact scalar equivalent on Python floats (for eight copies a loop of
    float operations costs a fraction of the numpy calls that would batch it).

    :param x: the values (an array or a list).
    :param bounds: ``(lower, upper)``, each one number or one per value.
    :param margin: the margins, one number or one per value.
    :param sigmoid: the sigmoid's name.
    """
    tolerance = replacements()["reward_utils"].tolerance
    values = x.tolist() if isinstance(x, np.ndarray) else list(x)
    lower, upper = (_per_value(bound, len(values)) for bound in bounds)
    return [
        tolerance(v, bounds=(lo, up), margin=m, sigmoid=sigmoid)
        for v, lo, up, m in zip(values, lower, upper, _per_value(margin, len(values)))
    ]


def _per_value(value: Any, n: int) -> list[Any]:
    if isinstance(value, np.ndarray) and value.ndim:
        return value.tolist()
    if isinstance(value, list):
        return value
    return [value] * n


def _hamacher() -> Callable[[Any, Any], Any]:
    from metaworld.utils.reward_utils import hamacher_product

    return hamacher_product


def _info(success: Any, near: Any, grasp: Any, grasp_reward: Any, in_place: Any, to_target: Any, reward: Any) -> dict:
    return {
        "success": success,
        "near_object": near,
        "grasp_success": grasp,
        "grasp_reward": grasp_reward,
        "in_place_reward": in_place,
        "obj_to_target": to_target,
        "unscaled_reward": reward,
    }


# --- the tasks -----------------------------------------------------------------------------------


def _reach(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[list[Any], list[dict[str, Any]]]:
    target = _targets(envs)
    tcp_to_target = row_norms(_tcp(envs) - target)
    in_place = tolerances(tcp_to_target, (0, 0.05), row_norms(_rows(envs, "hand_init_pos") - target), "long_tail")
    rewards, infos = [], []
    for d, p in zip(tcp_to_target.tolist(), in_place):
        rewards.append(10 * p)
        infos.append(_info(float(d <= 0.05), d, 1.0, d, p, d, 10 * p))
    return rewards, infos


def _drawer_open(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[list[Any], list[dict[str, Any]]]:
    gripper, handle, target = obs[:, :3], obs[:, 4:7], _targets(envs)
    handle_error = row_norms(handle - target)
    max_dist = np.array([float(env.maxDist) for env in envs])
    opening = tolerances(handle_error, (0, 0.02), max_dist, "long_tail")
    handle_init = target + np.stack([np.zeros_like(max_dist), max_dist, np.zeros_like(max_dist)], axis=1)
    scale = np.array([3.0, 3.0, 1.0])
    caging_margin = row_norms((handle_init - _rows(envs, "init_tcp")) * scale)
    caging = tolerances(row_norms((handle - gripper) * scale), (0, 0.01), caging_margin, "long_tail")
    rewards, infos = [], []
    columns = zip(handle_error.tolist(), row_norms(handle - gripper).tolist(), obs[:, 3], caging, opening)
    for error, gripper_error, gripped, cage, open_ in columns:
        reward = cage + open_
        reward *= 5.0
        rewards.append(reward)
        infos.append(_info(float(error <= 0.03), float(gripper_error <= 0.03), float(gripped > 0), cage, open_, error, reward))
    return rewards, infos


def _drawer_close(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[list[Any], list[dict[str, Any]]]:
    obj, target = obs[:, 4:7], _targets(envs)
    radius = np.array([env.TARGET_RADIUS for env in envs])
    obj_init = _rows(envs, "obj_init_pos")
    target_to_obj = row_norms(obj - target)
    in_place = tolerances(target_to_obj, (0, radius), np.abs(row_norms(obj_init - target) - radius), "long_tail")
    tcp_to_obj = row_norms(obj - _tcp(envs))
    reach = tolerances(tcp_to_obj, (0, 0.005), np.abs(row_norms(obj_init - _rows(envs, "init_tcp")) - 0.005), "gaussian")
    hamacher = _hamacher()
    rewards, infos = [], []
    columns = zip(target_to_obj, tcp_to_obj.tolist(), reach, in_place, actions[:, -1], radius.tolist())
    for to_target, to_obj, near, place, grip, r in columns:
        grasped = hamacher(near, min(max(0, grip), 1))
        reward = hamacher(grasped, place)
        if to_target <= r + 0.015:
            reward = 1.0
        reward *= 10
        rewards.append(reward)
        infos.append(_info(float(to_target <= r + 0.015), float(to_obj <= 0.01), 1.0, grasped, place, to_target, reward))
    return rewards, infos


def _button_press_topdown(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[list[Any], list[dict[str, Any]]]:
    obj, target = obs[:, 4:7], _targets(envs)
    tcp_to_obj = row_norms(obj - _tcp(envs))
    obj_to_target = np.abs(target[:, 2] - obj[:, 2])
    near = tolerances(tcp_to_obj, (0, 0.01), row_norms(obj - _rows(envs, "init_tcp")), "long_tail")
    pressed = tolerances(obj_to_target, (0, 0.005), _rows(envs, "_obj_to_target_init"), "long_tail")
    hamacher = _hamacher()
    rewards, infos = [], []
    for to_obj, to_target, opened, near_, pressed_ in zip(tcp_to_obj.tolist(), obj_to_target, obs[:, 3], near, pressed):
        reward = 5 * hamacher(1 - opened, near_)
        if to_obj <= 0.03:
            reward += 5 * pressed_
        rewards.append(reward)
        success, near_object = float(to_target <= 0.024), float(to_obj <= 0.05)
        infos.append(_info(success, near_object, float(opened > 0), near_, pressed_, to_target, reward))
    return rewards, infos


def _caging(
    envs: Sequence[Any],
    actions: np.ndarray,
    obj: np.ndarray,
    obj_radius: float,
    pad_success_thresh: float,
    xz_thresh: float,
    desired_gripper_effort: float = 1.0,
    high_density: bool = False,
) -> list[Any]:
    """``SawyerXYZEnv._gripper_caging_reward`` of every copy (as
    :class:`~sb3_erp.envs.metaworld_fast._FastSawyer`'s, without ``medium_density``)."""
    if any(env.obj_init_pos is None for env in envs):
        raise _PerCopy
    obj_init, init_tcp = _rows(envs, "obj_init_pos"), _rows(envs, "init_tcp")
    views = [env._fast_views for env in envs]
    caging_lr = []
    for k in (0, 1):  # the left pad, then the right
        pad_y = np.array([v.xpos[v.pad_bodies[k], 1] for v in views])
        margin = np.abs(np.abs(pad_y - obj_init[:, 1]) - pad_success_thresh)
        caging_lr.append(tolerances(np.abs(pad_y - obj[:, 1]), (obj_radius, pad_success_thresh), margin, "long_tail"))
    # norms of (x, z) pairs: sqrt(x.dot(x)) of two numbers
    dx, dz = obj_init[:, 0] - init_tcp[:, 0], obj_init[:, 2] - init_tcp[:, 2]
    xz_margin = np.sqrt(dx * dx + dz * dz) - xz_thresh
    tcp = _tcp(envs)
    dx, dz = tcp[:, 0] - obj[:, 0], tcp[:, 2] - obj[:, 2]
    caging_xz = tolerances(np.sqrt(dx * dx + dz * dz), (0, xz_thresh), xz_margin, "long_tail")
    hamacher = _hamacher()
    grasped = []
    for left, right, xz, grip in zip(*caging_lr, caging_xz, actions[:, -1]):
        caging = hamacher(hamacher(left, right), float(xz))
        gripper_closed = min(max(0, grip), desired_gripper_effort) / desired_gripper_effort
        caging_and_gripping = hamacher(caging, gripper_closed if caging > 0.97 else 0.0)
        if high_density:
            caging_and_gripping = (caging_and_gripping + caging) / 2
        grasped.append(caging_and_gripping)
    return grasped


def _push(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[list[Any], list[dict[str, Any]]]:
    obj, target = obs[:, 4:7], _targets(envs)
    grasped = _caging(envs, actions, obj, obj_radius=0.015, pad_success_thresh=0.05, xz_thresh=0.005, high_density=True)
    radius = np.array([env.TARGET_RADIUS for env in envs])
    target_to_obj = row_norms(obj - target)
    in_place = tolerances(target_to_obj, (0, radius), row_norms(_rows(envs, "obj_init_pos") - target), "long_tail")
    rewards, infos = [], []
    tcp_to_obj = row_norms(obj - _tcp(envs)).tolist()
    columns = zip(envs, tcp_to_obj, target_to_obj.tolist(), obs[:, 3], obj[:, 2], grasped, in_place, radius.tolist())
    for env, to_obj, to_target, opened, height, grasp, place, r in columns:
        reward = 2 * grasp
        if to_obj < 0.02 and opened > 0:
            reward += 1.0 + reward + 5.0 * place
        if to_target < r:
            reward = 10.0
        lifted = float(env.touching_main_object and (opened > 0) and (height - 0.02 > env.obj_init_pos[2]))
        rewards.append(reward)
        infos.append(_info(float(to_target <= r), float(to_obj <= 0.03), lifted, grasp, place, to_target, reward))
    return rewards, infos


def _door_open(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[list[Any], list[dict[str, Any]]]:
    # SawyerDoorEnvV3.compute_reward: _reward_grab_effort and _reward_pos over all copies.
    target = _targets(envs)
    views = [env._fast_views for env in envs]
    theta = [float(env.data.qpos[v.joint_qpos("doorjoint")]) for env, v in zip(envs, views)]
    grab = ((np.clip(actions[:, 3], -1, 1) + 1.0) / 2.0).tolist()
    hand, door = obs[:, :3], obs[:, 4:7] + np.array([-0.05, 0, 0])
    threshold = 0.12
    dx, dy = hand[:, 0] - door[:, 0], hand[:, 1] - door[:, 1]
    radius = np.sqrt(dx * dx + dy * dy)
    with np.errstate(divide="ignore", invalid="ignore"):
        floor = np.where(radius <= threshold, 0.0, 0.04 * np.log(radius - threshold) + 0.4)
    below = ~(hand[:, 2] >= floor)
    above_floor = [1.0] * len(envs)
    if below.any():
        lows = tolerances((floor - hand[:, 2])[below], (0.0, 0.01), (floor / 2.0)[below], "long_tail")
        for i, value in zip(np.flatnonzero(below).tolist(), lows):
            above_floor[i] = value
    in_place = tolerances(row_norms(hand - door - np.array([0.05, 0.03, -0.01])), (0, threshold / 2.0), 0.5, "long_tail")
    turned = tolerances(np.array([np.pi / 2.0 + np.pi / 6 - -t for t in theta]), (0, 0.5), np.pi / 3.0, "long_tail")
    hamacher = _hamacher()
    rewards, infos = [], []
    near_target = np.abs(obs[:, 4] - target[:, 0]) <= 0.08
    for t, g, floor_, place, turn, done in zip(theta, grab, above_floor, in_place, turned, near_target.tolist()):
        ready = hamacher(floor_, place)
        opened = 0.2 * float(t < -np.pi / 90.0) + 0.8 * turn
        reward = sum((2.0 * hamacher(ready, g), 8.0 * opened))
        if done:
            reward = 10.0
        rewards.append(reward)
        infos.append(_info(float(done), ready, g >= 0.5, g, opened, 0, reward))
    return rewards, infos


def _pick_place(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[list[Any], list[dict[str, Any]]]:
    target = _targets(envs)
    if any(env.obj_init_pos is None for env in envs):
        raise _PerCopy
    obj, tcp, obj_init = obs[:, 4:7], _tcp(envs), _rows(envs, "obj_init_pos")
    obj_to_target = row_norms(obj - target).tolist()
    in_place = tolerances(obj_to_target, (0, 0.05), row_norms(obj_init - target), "long_tail")
    hamacher = _hamacher()
    rewards, infos = [], []
    columns = zip(envs, obj.tolist(), obj[:, 2], tcp.tolist(), obs[:, 3], actions[:, -1], obj_to_target, in_place)
    for env, (ox, oy, oz), height, (tx, ty, tz), opened, grip, to_target, place in columns:
        # SawyerPickPlaceEnvV3._gripper_caging_reward, on Python floats
        left_y, right_y = (float(env._fast_views.xpos[pad, 1]) for pad in env._fast_views.pad_bodies)
        init_left, init_right = float(env.init_left_pad[1]), float(env.init_right_pad[1])
        right = _long_tail(oy - right_y, (0.015, 0.05), abs(abs(oy - init_right) - 0.05))
        left = _long_tail(left_y - oy, (0.015, 0.05), abs(abs(oy - init_left) - 0.05))
        y_caging = hamacher(left, right)
        # norms of the (x, 0, z) vectors metaworld builds by adding (0, -y, 0)
        xz = norm3((tx + 0.0) - (ox + 0.0), (ty + -ty) - (oy + -oy), (tz + 0.0) - (oz + 0.0))
        (ix, iy, iz), (cx, cy, cz) = env.obj_init_pos.tolist(), env.init_tcp.tolist()
        xz_margin = np.float64(norm3((ix + 0.0) - (cx + 0.0), (iy + -iy) - (cy + -cy), (iz + 0.0) - (cz + 0.0))) - 0.005
        caging = hamacher(y_caging, _long_tail(xz, (0, 0.005), xz_margin))
        gripping = min(max(0, grip), 1) if caging > 0.97 else 0.0
        grasp = (hamacher(caging, gripping) + caging) / 2
        to_obj = norm3(ox - tx, oy - ty, oz - tz)
        reward = hamacher(grasp, place)
        if to_obj < 0.02 and (opened > 0) and (height - 0.01 > env.obj_init_pos[2]):
            reward += 1.0 + 5.0 * place
        if to_target < 0.05:
            reward = 10.0
        lifted = float(env.touching_main_object and (opened > 0) and (height - 0.02 > env.obj_init_pos[2]))
        rewards.append(reward)
        infos.append(_info(float(to_target <= 0.07), float(to_obj <= 0.03), lifted, grasp, place, to_target, reward))
    return rewards, infos


def _long_tail(x: Any, bounds: tuple[Any, Any], margin: Any) -> Any:
    """metaworld's ``tolerance`` of one number with the long-tail sigmoid (its exact equivalent)."""
    return replacements()["reward_utils"].tolerance(x, bounds=bounds, margin=margin, sigmoid="long_tail")


def _rect_prism(curr: Sequence[float], zero: Sequence[float], one: Sequence[float]) -> Any:
    """``reward_utils.rect_prism_tolerance`` on Python floats, its result's type numpy's."""

    def in_range(a: float, b: float, c: float) -> float:
        return float(b <= a <= c) if c >= b else float(c <= a <= b)

    if not (in_range(curr[0], zero[0], one[0]) and in_range(curr[1], zero[1], one[1]) and in_range(curr[2], zero[2], one[2])):
        return 1.0
    diff = [o - z for o, z in zip(one, zero)]
    if 0.0 in diff:
        raise _PerCopy  # numpy divides by zero where Python raises
    scales = [(c - z) / d for c, z, d in zip(curr, zero, diff)]
    return np.float64(scales[0] * scales[1] * scales[2])


_PEG_BOXES = tuple(f"{corner}_corner_collision_box_{k}" for k in (1, 2) for corner in ("bottom_right", "top_left"))


def _peg_insert_side(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[list[Any], list[dict[str, Any]]]:
    target = _targets(envs)
    if any(env.obj_init_pos is None for env in envs):
        raise _PerCopy
    obj = obs[:, 4:7]
    views = [env._fast_views for env in envs]
    head = np.array([v.row("site_xpos", "pegHead") for v in views])
    scale = np.array([1.0, 2.0, 2.0])
    radius = np.array([env.TARGET_RADIUS for env in envs])
    obj_to_target = row_norms((head - target) * scale).tolist()
    in_place = tolerances(
        obj_to_target, (0, radius), row_norms((_rows(envs, "peg_head_pos_init") - target) * scale), "long_tail"
    )
    grasped = _caging(envs, actions, obj, obj_radius=0.0075, pad_success_thresh=0.03, xz_thresh=0.005, high_density=True)
    hamacher = _hamacher()
    rewards, infos = [], []
    columns = zip(envs, views, row_norms(obj - _tcp(envs)).tolist(), obs[:, 3], obj[:, 2], head.tolist())
    for (env, v, to_obj, opened, height, curr), to_target, place, grasp in zip(columns, obj_to_target, in_place, grasped):
        brc1, tlc1, brc2, tlc2 = (v.row("site_xpos", site).tolist() for site in _PEG_BOXES)
        boxes = hamacher(_rect_prism(curr, brc2, tlc2), _rect_prism(curr, brc1, tlc1))
        place = hamacher(place, boxes)
        lifted = height - 0.01 > env.obj_init_pos[2]
        if to_obj < 0.08 and (opened > 0) and lifted:
            grasp = 1.0
        reward = hamacher(grasp, place)
        if to_obj < 0.08 and (opened > 0) and lifted:
            reward += 1.0 + 5 * place
        if to_target <= 0.07:
            reward = 10.0
        grasp_success = float(to_obj < 0.02 and (opened > 0) and (height - 0.01 > env.obj_init_pos[2]))
        rewards.append(reward)
        infos.append(_info(float(to_target <= 0.07), float(to_obj <= 0.03), grasp_success, grasp, place, to_target, reward))
    return rewards, infos


def _window(site: str, init_x: str, sigmoid: str) -> BatchedReward:
    """window-open's and window-close's reward: they differ in the handle's site, the attribute
    the handle's first x is read from, and the reach term's sigmoid."""

    def reward(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[list[Any], list[dict[str, Any]]]:
        obj = np.array([env._fast_views.row("site_xpos", site) for env in envs])
        target = _targets(envs)
        radius = np.array([env.TARGET_RADIUS for env in envs])
        # norm of a number: sqrt(x.dot(x)) of its one-element array
        along = obj[:, 0] - target[:, 0]
        target_to_obj = np.sqrt(along * along)
        along_init = _rows(envs, init_x)[:, 0] - target[:, 0]
        in_place = tolerances(target_to_obj, (0, radius), np.abs(np.sqrt(along_init * along_init) - radius), "long_tail")
        tcp_to_obj = row_norms(obj - _tcp(envs))
        handle_init = _rows(envs, "window_handle_pos_init")
        reach = tolerances(tcp_to_obj, (0, 0.02), np.abs(row_norms(handle_init - _rows(envs, "init_tcp")) - 0.02), sigmoid)
        hamacher = _hamacher()
        rewards, infos = [], []
        columns = zip(target_to_obj.tolist(), tcp_to_obj.tolist(), reach, in_place, radius.tolist())
        for to_target, to_obj, near, place, r in columns:
            value = 10 * hamacher(near, place)
            rewards.append(value)
            infos.append(_info(float(to_target <= r), float(to_obj <= 0.05), 1.0, near, place, to_target, value))
        return rewards, infos

    return reward


def _objects(
    position: tuple[str, str], offset: Sequence[float] | None = None, quat: tuple[str, str] | None = None
) -> ObjectRows:
    """One object at the live row ``position`` (``(field, name)``, as ``_Views.row`` takes it),
    plus ``offset``; its quaternion the row ``quat`` (``"xquat"``), or that of the rotation
    matrix ``quat`` (a ``..._xmat`` row, as scipy's ``from_matrix`` gives it), or zeros."""
    shift = None if offset is None else np.array(offset)

    def objects(envs: Sequence[Any], curr: np.ndarray) -> None:
        views = [env._fast_views for env in envs]
        positions = np.array([v.row(*position) for v in views])
        curr[:, 4:7] = positions if shift is None else positions + shift
        if quat is not None:
            rows = [v.row(*quat) for v in views]
            if quat[0].endswith("xmat"):
                rotation = replacements()["Rotation"]
                rows = [rotation.from_matrix(row.reshape(3, 3)).as_quat() for row in rows]
            curr[:, 7:11] = rows

    return objects


#: Batched rewards by metaworld env class name.
REWARDS: dict[str, BatchedReward] = {
    "SawyerReachEnvV3": _reach,
    "SawyerDrawerOpenEnvV3": _drawer_open,
    "SawyerDrawerCloseEnvV3": _drawer_close,
    "SawyerButtonPressTopdownEnvV3": _button_press_topdown,
    "SawyerPushEnvV3": _push,
    "SawyerPickPlaceEnvV3": _pick_place,
    "SawyerPegInsertionSideEnvV3": _peg_insert_side,
    "SawyerDoorEnvV3": _door_open,
    "SawyerWindowOpenEnvV3": _window("handleOpenStart", "obj_init_pos", "long_tail"),
    "SawyerWindowCloseEnvV3": _window("handleCloseStart", "window_handle_pos_init", "gaussian"),
}
#: Batched object rows (``_get_pos_objects``, ``_get_quat_objects``) by metaworld env class name.
OBJECTS: dict[str, ObjectRows] = {
    **dict.fromkeys(
        ("SawyerReachEnvV3", "SawyerPushEnvV3", "SawyerPickPlaceEnvV3"),
        _objects(("xpos", "obj"), quat=("geom_xmat", "objGeom")),
    ),
    "SawyerDoorEnvV3": _objects(("geom_xpos", "handle"), quat=("geom_xmat", "handle")),
    "SawyerDrawerOpenEnvV3": _objects(("xpos", "drawer_link"), (0.0, -0.16, 0.0), ("xquat", "drawer_link")),
    "SawyerDrawerCloseEnvV3": _objects(("xpos", "drawer_link"), (0.0, -0.16, 0.05)),
    "SawyerButtonPressTopdownEnvV3": _objects(("xpos", "button"), (0.0, 0.0, 0.193), ("xquat", "button")),
    "SawyerPegInsertionSideEnvV3": _objects(("site_xpos", "pegGrasp"), quat=("site_xmat", "pegGrasp")),
    "SawyerWindowOpenEnvV3": _objects(("site_xpos", "handleOpenStart")),
    "SawyerWindowCloseEnvV3": _objects(("site_xpos", "handleCloseStart")),
}


def _task_class(env: Any) -> str | None:
    return next((cls.__name__ for cls in type(env).__mro__ if cls.__module__.startswith("metaworld.")), None)


def batched_reward(env: Any) -> BatchedReward | None:
    """The batched reward of ``env``'s task, or ``None`` (each copy's own ``evaluate_state``).

    :param env: one copy, a :func:`~sb3_erp.envs.metaworld_fast.fast_class` env.
    """
    if getattr(env, "reward_function_version", None) != "v2" or not dot_sums_in_order():
        return None  # the norms below sum products in order
    reward = REWARDS.get(_task_class(env) or "")
    if reward is None:
        return None

    def checked(envs: Sequence[Any], obs: np.ndarray, actions: np.ndarray) -> tuple[Any, list[dict[str, Any]]]:
        try:
            return reward(envs, obs, actions)
        except _PerCopy:
            pass
        rewards, infos = [], []
        for env, row, action in zip(envs, obs, actions):
            value, info = env.evaluate_state(row, action)
            rewards.append(value)
            infos.append(info)
        return rewards, infos

    return checked


def batched_objects(env: Any) -> ObjectRows | None:
    """The batched object rows of ``env``'s task, or ``None`` (each copy's own methods).

    :param env: one copy, a :func:`~sb3_erp.envs.metaworld_fast.fast_class` env.
    """
    return OBJECTS.get(_task_class(env) or "")
