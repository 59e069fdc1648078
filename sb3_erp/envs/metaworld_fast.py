"""Meta-World's own env classes with the Python of their step replaced by exact equivalents.

A Meta-World step is mostly Python, not physics: ``SawyerXYZEnv.touching_object`` iterates over
every contact twice, each object quaternion goes through scipy's ``Rotation.from_matrix`` (with
an orthogonality check and a determinant), ``reward_utils.tolerance`` runs half a dozen numpy
calls on one number, the observation is assembled with ``hstack`` and ``split``. :func:`fast_class`
derives, from a metaworld env class, a subclass in which these give the same numbers by shorter
ways; everything else (goals, resets, every task's reward arithmetic) is metaworld's own code.

- the quaternion of a rotation matrix, ``reward_utils.tolerance`` of a number and
  ``np.linalg.norm`` of a vector: :mod:`sb3_erp.envs.metaworld_equivalents`, the same bits;
- ``touching_object``: the contacts' geom pairs as arrays, the matching contacts' forces summed
  in contact order as metaworld sums them;
- the observation: written into one array instead of stacked;
- the reset: ``SawyerXYZEnv.reset`` calls ``reset_model`` twice, the second time after
  ``mj_resetData``; the first call keeps its goal draws and model writes but leaves out the hand's
  50 settling steps, whose physics ``mj_resetData`` wipes;
- the goal sites metaworld writes into ``site_xpos`` after each step are written only where they
  survive (an unstable simulation's early return): ``mj_forward`` recomputes them otherwise.

The task methods keep their code; they are rebound (:func:`_rebound`) to globals in which
``Rotation``, ``reward_utils`` and ``np`` are these equivalents. The equality tests compare every
observation, reward and info entry with metaworld's own env, bit for bit.
"""

from __future__ import annotations

import dis
import functools
import math
import sys
import types
from typing import Any

import mujoco
import numpy as np

from sb3_erp.common.multitask.vec_env import clip_ufunc
from sb3_erp.envs.metaworld_equivalents import replacements


def _rebound(func: types.FunctionType) -> types.FunctionType:
    """``func`` with the same code, defaults and closure, whose globals see :func:`_replacements`;
    a function it wraps (a decorator's closure) rebound too."""
    cells = func.__closure__ or ()
    inner = [cell.cell_contents if _is_function(cell) else None for cell in cells]
    rebound_inner = [_rebound(f) if f is not None else None for f in inner]
    closure_changed = any(a is not b for a, b in zip(inner, rebound_inner))
    replaced = {k: v for k, v in replacements().items() if k in _names(func, closures=False) and k in func.__globals__}
    if not replaced and not closure_changed:
        return func
    closure = (
        tuple(types.CellType(new) if new is not None else cell for cell, new in zip(cells, rebound_inner))
        if closure_changed
        else func.__closure__
    )
    new_func = types.FunctionType(func.__code__, {**func.__globals__, **replaced}, func.__name__, func.__defaults__, closure)
    new_func.__kwdefaults__ = func.__kwdefaults__
    new_func.__qualname__ = func.__qualname__
    new_func.__dict__.update(func.__dict__)
    return new_func


def _is_function(cell: Any) -> bool:
    try:
        return isinstance(cell.cell_contents, types.FunctionType)
    except ValueError:  # an empty cell
        return False


def _names(func: Any, closures: bool = True) -> set[str]:
    """The global and attribute names ``func``'s code (its nested code, and with ``closures`` the
    functions in its closure) uses."""
    if isinstance(func, property):
        return set().union(*(_names(f) for f in (func.fget, func.fset) if f is not None))
    if isinstance(func, (staticmethod, classmethod)):
        func = func.__func__
    code = getattr(func, "__code__", None)
    if code is None:
        return set()
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names.update(const.co_names)
    if closures:
        for cell in func.__closure__ or ():
            if _is_function(cell):
                names |= _names(cell.cell_contents)
    return names


def _rebound_member(value: Any) -> Any:
    if isinstance(value, types.FunctionType):
        return _rebound(value)
    if isinstance(value, property):
        fget, fset = value.fget, value.fset
        return property(
            _rebound(fget) if isinstance(fget, types.FunctionType) else fget,
            _rebound(fset) if isinstance(fset, types.FunctionType) else fset,
            value.fdel,
            value.__doc__,
        )
    if isinstance(value, staticmethod) and isinstance(value.__func__, types.FunctionType):
        return staticmethod(_rebound(value.__func__))
    return value


# --- the base class's per-step methods ------------------------------------------------------------


_ROW_KINDS = {"geom": mujoco.mjtObj.mjOBJ_GEOM, "site": mujoco.mjtObj.mjOBJ_SITE}


class _Views:
    """One env's MjData arrays and name ids, looked up once: a named accessor (``data.body("hand")``)
    or a fresh attribute view costs more than the few numbers read through it, and MuJoCo never
    reallocates an ``MjData``'s arrays."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.data = data
        self.xpos = data.xpos
        self.site_xpos = data.site_xpos
        self.mocap_pos = data.mocap_pos
        self.mocap_quat = data.mocap_quat
        self.ctrl = data.ctrl
        self.ids: dict[tuple[int, str], int] = {}
        body, site, geom = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_GEOM
        self.hand = self.id(body, "hand")
        self.claws = (self.id(body, "rightclaw"), self.id(body, "leftclaw"))
        self.fingers = (self.id(site, "rightEndEffector"), self.id(site, "leftEndEffector"))
        self.pads = (self.id(geom, "leftpad_geom"), self.id(geom, "rightpad_geom"))
        self.pad_bodies = (self.id(body, "leftpad"), self.id(body, "rightpad"))
        self.mocap = int(model.body_mocapid[self.id(body, "mocap")])
        # Live rows: views of the positions the observation and the rewards read at every step.
        self.hand_xpos = self.xpos[self.hand]
        self.claw_xpos = (self.xpos[self.claws[0]], self.xpos[self.claws[1]])
        self.finger_xpos = (self.site_xpos[self.fingers[0]], self.site_xpos[self.fingers[1]])
        self.field_rows: dict[tuple[str, str], np.ndarray] = {}

    def id(self, kind: mujoco.mjtObj, name: str) -> int:
        key = (int(kind), name)
        found = self.ids.get(key)
        if found is None:
            found = mujoco.mj_name2id(self.model, kind, name)
            if found < 0:
                raise KeyError(f"Invalid name '{name}'.")  # the accessors' error
            self.ids[key] = found
        return found

    def row(self, field: str, name: str) -> np.ndarray:
        """The live row of ``MjData`` field ``field`` of the object ``name``: a geom's for a
        ``geom_`` field (``"geom_xmat"``), a site's for a ``site_`` field, else a body's (``"xquat"``)."""
        key = (field, name)
        row = self.field_rows.get(key)
        if row is None:
            kind = _ROW_KINDS.get(field.split("_")[0], mujoco.mjtObj.mjOBJ_BODY)
            row = self.field_rows[key] = getattr(self.data, field)[self.id(kind, name)]
        return row

    def joint_qpos(self, name: str) -> int:
        """The address in ``qpos`` of joint ``name``'s (first) coordinate."""
        return int(self.model.jnt_qposadr[self.id(mujoco.mjtObj.mjOBJ_JOINT, name)])


class _FastSawyer:
    """The per-step methods of ``SawyerXYZEnv`` (and gymnasium's ``MujocoEnv``), giving the same
    results with less Python."""

    #: Whether the task reads what ``mj_rnePostConstraint`` fills (accelerations, body forces).
    _reads_body_forces = True

    _fast_views: _Views

    def __getattr__(self, name: str) -> Any:
        # Only reached when the attribute is missing: the views of an env made some other way
        # than fast_env (an unpickled copy), made at first use.
        if name == "_fast_views":
            views = self.__dict__["_fast_views"] = _Views(self.model, self.data)  # type: ignore[attr-defined]
            return views
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def get_body_com(self, body_name: str) -> np.ndarray:
        return self._fast_views.row("xpos", body_name)

    def get_endeff_pos(self) -> np.ndarray:
        return self._fast_views.hand_xpos

    @property
    def tcp_center(self) -> np.ndarray:
        right, left = self._fast_views.finger_xpos
        return (right + left) / 2.0

    def _get_site_pos(self, site_name: str) -> np.ndarray:
        return self._fast_views.row("site_xpos", site_name).copy()

    def _set_pos_site(self, name: str, pos: np.ndarray) -> None:
        assert isinstance(pos, np.ndarray)
        assert pos.ndim == 1
        self._fast_views.row("site_xpos", name)[:] = pos[:3]

    def touching_object(self, object_geom_id: int) -> bool:
        # metaworld's test on every contact, over the contacts' geom pairs as Python ints (a
        # handful of contacts: cheaper than numpy masks); each pad's forces summed from 0 in
        # contact order, as metaworld's sum() of a generator does.
        data = self.data  # type: ignore[attr-defined]
        left_pad, right_pad = self._fast_views.pads
        contact = data.contact
        left = right = 0
        address = forces = None
        for i, (geom1, geom2) in enumerate(contact.geom.tolist()):
            if object_geom_id != geom1 and object_geom_id != geom2:
                continue
            on_left = left_pad == geom1 or left_pad == geom2
            on_right = right_pad == geom1 or right_pad == geom2
            if not (on_left or on_right):
                continue
            if address is None:
                address, forces = contact.efc_address, data.efc_force
            if on_left:
                left = left + forces[address[i]]
            if on_right:
                right = right + forces[address[i]]
        return 0 < left and 0 < right

    def _gripper_caging_reward(
        self,
        action: np.ndarray,
        obj_pos: np.ndarray,
        obj_radius: float,
        pad_success_thresh: float,
        object_reach_radius: float,
        xz_thresh: float,
        desired_gripper_effort: float = 1.0,
        high_density: bool = False,
        medium_density: bool = False,
    ) -> Any:
        # SawyerXYZEnv._gripper_caging_reward: the pads' y distances on Python floats (the same
        # float64 operations numpy does on its 2-element arrays), the x-z norms through numpy's dot
        # as metaworld's norm, the gripper term on metaworld's own (float32) expression.
        assert self.obj_init_pos is not None, "`obj_init_pos` must be initialized before calling this function."  # type: ignore[attr-defined]
        if high_density and medium_density:
            raise ValueError("Can only be either high_density or medium_density")
        fast = replacements()
        utils, norm = fast["reward_utils"], fast["np"].linalg.norm
        tolerance, hamacher = utils.tolerance, utils.hamacher_product
        views = self._fast_views
        obj_init = self.obj_init_pos  # type: ignore[attr-defined]
        obj_y, init_y = float(obj_pos[1]), float(obj_init[1])
        caging_lr = []
        for pad in views.pad_bodies:
            pad_y = float(views.xpos[pad, 1])
            caging_lr.append(
                tolerance(
                    abs(pad_y - obj_y),
                    bounds=(obj_radius, pad_success_thresh),
                    margin=abs(abs(pad_y - init_y) - pad_success_thresh),
                    sigmoid="long_tail",
                )
            )
        caging_y = hamacher(*caging_lr)
        init_tcp = self.init_tcp  # type: ignore[attr-defined]
        caging_xz_margin = norm(np.array((obj_init[0] - init_tcp[0], obj_init[2] - init_tcp[2]))) - xz_thresh
        tcp = self.tcp_center
        caging_xz = tolerance(
            norm(np.array((tcp[0] - obj_pos[0], tcp[2] - obj_pos[2]))),
            bounds=(0, xz_thresh),
            margin=caging_xz_margin,
            sigmoid="long_tail",
        )
        gripper_closed = min(max(0, action[-1]), desired_gripper_effort) / desired_gripper_effort
        caging = hamacher(caging_y, float(caging_xz))
        gripping = gripper_closed if caging > 0.97 else 0.0
        caging_and_gripping = hamacher(caging, gripping)
        if high_density:
            caging_and_gripping = (caging_and_gripping + caging) / 2
        if medium_density:
            tcp_to_obj = norm(obj_pos - tcp)
            tcp_to_obj_init = norm(obj_init - init_tcp)
            reach_margin = abs(tcp_to_obj_init - object_reach_radius)
            reach = tolerance(tcp_to_obj, bounds=(0, object_reach_radius), margin=reach_margin, sigmoid="long_tail")
            caging_and_gripping = (caging_and_gripping + float(reach)) / 2
        return caging_and_gripping

    def _get_curr_obs_combined_no_goal(self) -> np.ndarray:
        views = self._fast_views
        obs = np.zeros(4 + self._obs_obj_max_len)  # type: ignore[attr-defined]
        obs[:3] = self.get_endeff_pos()
        between = views.claw_xpos[0] - views.claw_xpos[1]
        # np.clip of the norm over 0.1 on a Python float: the same IEEE sqrt and division, and
        # min/max pass a NaN on as np.clip does.
        obs[3] = min(max(math.sqrt(between.dot(between)) / 0.1, 0.0), 1.0)
        place_objects(self, obs)
        return obs

    def _get_obs(self) -> np.ndarray:
        curr = self._get_curr_obs_combined_no_goal()
        size = len(curr)
        obs = np.zeros(2 * size + 3)
        obs[:size] = curr
        obs[size : 2 * size] = self._prev_obs  # type: ignore[attr-defined]
        if not self._partially_observable:  # type: ignore[attr-defined]
            obs[2 * size :] = self._get_pos_goal()  # type: ignore[attr-defined]
        self._prev_obs = curr
        return obs

    def set_xyz_action(self, action: np.ndarray) -> None:
        # SawyerXYZEnv.set_xyz_action's arithmetic: float32 action and scale, float64 mocap.
        pos_delta = clip_ufunc(action, -1, 1) * self.action_scale  # type: ignore[attr-defined]
        views = self._fast_views
        new_mocap_pos = views.mocap_pos + pos_delta[None]
        new_mocap_pos[0, :] = clip_ufunc(new_mocap_pos[0, :], self.mocap_low, self.mocap_high)  # type: ignore[attr-defined]
        views.mocap_pos[:] = new_mocap_pos
        views.mocap_quat[:] = _MOCAP_QUAT

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        # SawyerXYZEnv.reset runs reset_model twice, the second time after MuJoCo's mj_resetData:
        # the first call's goal draws and model writes count, its hand physics is wiped. So the
        # first call leaves that physics out (_reset_hand), the second runs it.
        from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

        self.curr_path_length = 0
        self._hand_physics = False
        try:
            self.reset_model()  # type: ignore[attr-defined]
        finally:
            self._hand_physics = True
        obs, info = MujocoEnv.reset(self)  # type: ignore[arg-type]
        self._prev_obs = obs[:18].copy()
        obs[18:36] = self._prev_obs
        return obs.astype(np.float64), info

    def _reset_hand(self, steps: int = 50) -> None:
        # SawyerXYZEnv._reset_hand: the mocap held at the hand's start for `steps` steps with the
        # gripper open; mj_rnePostConstraint only for a task that reads what it fills.
        views = self._fast_views
        if self.__dict__.get("_hand_physics", True):
            model, data = self.model, self.data  # type: ignore[attr-defined]
            ctrl, frame_skip = views.ctrl, self.frame_skip  # type: ignore[attr-defined]
            for _ in range(steps):
                views.mocap_pos[views.mocap] = self.hand_init_pos  # type: ignore[attr-defined]
                views.mocap_quat[views.mocap] = _MOCAP_QUAT
                ctrl[0], ctrl[1] = -1.0, 1.0
                mujoco.mj_step(model, data, nstep=frame_skip)
                if self._reads_body_forces:
                    mujoco.mj_rnePostConstraint(model, data)
        self.init_tcp = self.tcp_center

    def step(self, action: np.ndarray) -> tuple[np.ndarray, Any, bool, bool, dict[str, Any]]:
        if not self._set_task_called:  # type: ignore[attr-defined]
            raise RuntimeError("You must call env.set_task before using env.step")
        assert len(action) == 4, f"Actions should be size 4, got {len(action)}"
        self.set_xyz_action(action[:3])
        return self._step_moved(action)

    def _simulate(self, grip: Any) -> None:
        """SawyerXYZEnv.step's simulation once the mocap has moved: gymnasium's do_simulation
        inlined, the gripper driven by ``grip`` (the action's last entry), the path length counted.

        :param grip: the gripper's command.
        """
        if self.curr_path_length >= self.max_path_length:  # type: ignore[attr-defined]
            raise ValueError("You must reset the env manually once truncate==True")
        model, data = self.model, self.data  # type: ignore[attr-defined]
        ctrl = self._fast_views.ctrl
        ctrl[0] = grip
        ctrl[1] = -grip
        mujoco.mj_step(model, data, nstep=self.frame_skip)  # type: ignore[attr-defined]
        if self._reads_body_forces:
            mujoco.mj_rnePostConstraint(model, data)
        self.curr_path_length += 1  # type: ignore[attr-defined]

    def _step_moved(self, action: np.ndarray, copy_obs: bool = True) -> tuple[np.ndarray, Any, bool, bool, dict[str, Any]]:
        """The rest of ``step`` once the mocap has moved (``set_xyz_action``): SawyerXYZEnv.step
        with gymnasium's do_simulation inlined. Left out unless the task reads its results:
        mj_rnePostConstraint, which fills only accelerations and body forces (the mj_forward
        after it is physics: it writes the next step's warm start).

        :param action: the step's action (its last entry drives the gripper).
        :param copy_obs: return a copy of the observation, as metaworld does; without, the array
            the env also keeps as its last stable observation, for a caller that copies it at once.
        """
        self._simulate(action[-1])
        if self._did_see_sim_exception:  # type: ignore[attr-defined]
            # Only here do the goal sites written into site_xpos survive: mj_forward below
            # recomputes every site's position from the model.
            for site in self._target_site_config:  # type: ignore[attr-defined]
                self._set_pos_site(*site)
            return self._last_stable_obs, 0.0, False, False, dict(_UNSTABLE_INFO)  # type: ignore[attr-defined]
        mujoco.mj_forward(self.model, self.data)  # type: ignore[attr-defined]
        space = self.sawyer_observation_space  # type: ignore[attr-defined]
        obs = clip_ufunc(self._get_obs(), space.low, space.high)
        self._last_stable_obs = obs
        reward, info = self.evaluate_state(obs, action)  # type: ignore[attr-defined]
        truncate = self.curr_path_length == self.max_path_length  # type: ignore[attr-defined]
        return np.array(obs, dtype=np.float64) if copy_obs else obs, reward, False, truncate, info


def place_objects(env: Any, obs: np.ndarray) -> None:
    """Write ``env``'s object positions and quaternions into ``obs`` (its observation without the
    goal) as metaworld's ``hstack`` and ``split`` lay them out: position then quaternion per object."""
    obj_pos = env._get_pos_objects()
    obj_quat = env._get_quat_objects()
    n = len(obj_pos) // 3
    if len(obj_pos) % 3 or len(obj_quat) != 4 * n:
        raise ValueError(f"{type(env).__name__}: {len(obj_pos)} object positions and {len(obj_quat)} quaternion values")
    if n == 1:
        obs[4:7] = obj_pos
        obs[7:11] = obj_quat
    else:
        for k in range(n):
            obs[4 + 7 * k : 7 + 7 * k] = obj_pos[3 * k : 3 * k + 3]
            obs[7 + 7 * k : 11 + 7 * k] = obj_quat[4 * k : 4 * k + 4]


_MOCAP_QUAT = np.array([1, 0, 1, 0])
#: metaworld's step info after the simulation went unstable.
_UNSTABLE_INFO = {
    "success": False,
    "near_object": 0.0,
    "grasp_success": False,
    "grasp_reward": 0.0,
    "in_place_reward": 0.0,
    "obj_to_target": 0.0,
    "unscaled_reward": 0.0,
}
#: MjData fields only ``mj_rnePostConstraint`` fills.
_BODY_FORCE_NAMES = frozenset({"cacc", "cfrc_ext", "cfrc_int"})


@functools.cache
def fast_class(cls: type) -> type:
    """A subclass of the metaworld env class ``cls`` whose step gives the same results faster.

    Methods the task class (or a class between it and ``SawyerXYZEnv``) defines itself are kept,
    rebound to the fast ``Rotation``, ``reward_utils`` and ``np``; ``SawyerXYZEnv``'s (and
    ``MujocoEnv``'s) per-step methods are replaced by :class:`_FastSawyer`'s where the task does
    not override them. ``mj_rnePostConstraint`` runs after each step only for a task whose code
    reads what it fills.

    :param cls: a subclass of metaworld's ``SawyerXYZEnv``.
    """
    from metaworld.sawyer_xyz_env import SawyerXYZEnv

    if not (isinstance(cls, type) and issubclass(cls, SawyerXYZEnv)):
        raise TypeError(f"{cls!r} is not a metaworld SawyerXYZEnv class")
    bases = {SawyerXYZEnv, *SawyerXYZEnv.__mro__[1:]}
    namespace: dict[str, Any] = {"__module__": __name__, "__doc__": f"{cls.__name__} with a faster, identical step."}
    for name, value in vars(_FastSawyer).items():
        if (name.startswith("__") and name != "__getattr__") or name in ("_reads_body_forces", "_fast_views"):
            continue
        defining = next((klass for klass in cls.__mro__ if name in vars(klass)), None)
        if defining is None or defining in bases:  # not a task's own
            namespace[name] = value
    seen: set[str] = set(namespace)
    reads_body_forces = False
    for klass in cls.__mro__:
        if not klass.__module__.startswith("metaworld."):
            continue
        for name, value in vars(klass).items():
            if name in seen or name.startswith("__"):
                continue
            seen.add(name)
            reads_body_forces = reads_body_forces or bool(_names(value) & _BODY_FORCE_NAMES)
            if not isinstance(value, functools.cached_property):
                rebound = _rebound_member(value)
                if rebound is not value:
                    namespace[name] = rebound
    namespace["_reads_body_forces"] = reads_body_forces
    fast = type(f"Fast{cls.__name__}", (cls,), namespace)
    _point_static_calls(fast, cls)
    return fast


def _point_static_calls(fast: type, cls: type) -> None:
    """In ``fast``'s rebound methods, a task class named to reach its static methods
    (``SawyerDoorEnvV3._reward_pos(...)``) is ``fast``, whose copies are rebound.

    A class's name is pointed at ``fast`` (in the function's own globals, which :func:`_rebound`
    copied) only where every use of it reads an attribute (``fast``'s are the class's or their
    exact equivalents); a function that uses it otherwise (``isinstance``, ``super``) keeps the
    original class.
    """
    classes = {klass.__name__: klass for klass in cls.__mro__ if klass.__module__.startswith("metaworld.")}
    for value in vars(fast).values():
        funcs = [value.fget, value.fset] if isinstance(value, property) else [getattr(value, "__func__", value)]
        for func in funcs:
            if not isinstance(func, types.FunctionType) or func.__globals__ is vars(sys.modules[func.__module__]):
                continue  # not a rebound copy: its globals are its module's
            reads, other = _global_uses(func.__code__)
            for name in reads - other:
                if name in classes and func.__globals__.get(name) is classes[name]:
                    func.__globals__[name] = fast


def _global_uses(code: types.CodeType) -> tuple[set[str], set[str]]:
    """The global names ``code`` (and its nested code) uses only to read an attribute
    (``NAME.attr``), and those it uses otherwise."""
    reads: set[str] = set()
    other: set[str] = set()
    instructions = list(dis.get_instructions(code))
    for here, after in zip(instructions, [*instructions[1:], None]):
        if here.opname == "LOAD_GLOBAL":
            attribute = after is not None and after.opname in ("LOAD_ATTR", "LOAD_METHOD")
            (reads if attribute else other).add(here.argval)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            nested_reads, nested_other = _global_uses(const)
            reads |= nested_reads
            other |= nested_other
    return reads, other


def fast_env(env: Any) -> Any:
    """``env`` (an unwrapped metaworld env) with its class swapped for :func:`fast_class`'s and
    its views looked up."""
    env.__class__ = fast_class(type(env))
    env._fast_views = _Views(env.model, env.data)
    return env
