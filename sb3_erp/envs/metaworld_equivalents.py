"""Exact equivalents of the library calls a Meta-World step makes, for the arguments it makes them
with (anything else goes to the library's own function):

- the quaternion of a rotation matrix: scipy's algorithm (Markley's, then a 4-norm) written on
  Python floats, same operations in the same order, so the same bits; matrices that are not
  orthogonal to well within scipy's 1e-12 (never MuJoCo's) still go to scipy;
- ``reward_utils.tolerance`` for a scalar ``x`` with the ``long_tail`` or ``gaussian`` sigmoid:
  the same operations on scalars (numpy's where a transcendental function is involved);
- ``np.linalg.norm`` of a vector: numpy's own ``sqrt(x.dot(x))`` without the generic checks.

:func:`replacements` gives them as the globals :mod:`sb3_erp.envs.metaworld_fast` rebinds the
task code to.
"""

from __future__ import annotations

import functools
import math
import types
from typing import Any

import numpy as np

# --- the quaternion of a rotation matrix ---------------------------------------------------------


def quat_from_matrix(matrix: np.ndarray) -> np.ndarray | None:
    """scipy's ``Rotation.from_matrix(matrix).as_quat()`` (x, y, z, w) of one 3x3 matrix, the same
    bits; ``None`` if the matrix is not clearly a rotation (scipy would orthogonalise it or raise).

    :param matrix: a 3x3 (or 9-element) float64 matrix.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = matrix.ravel().tolist()
    # scipy orthogonalises a matrix whose Gramian is off the identity by more than 1e-12 and
    # rejects a non-positive determinant: only matrices far inside both limits are taken here.
    if not (
        abs(m00 * m00 + m01 * m01 + m02 * m02 - 1.0) < 1e-13
        and abs(m10 * m10 + m11 * m11 + m12 * m12 - 1.0) < 1e-13
        and abs(m20 * m20 + m21 * m21 + m22 * m22 - 1.0) < 1e-13
        and abs(m00 * m10 + m01 * m11 + m02 * m12) < 1e-13
        and abs(m00 * m20 + m01 * m21 + m02 * m22) < 1e-13
        and abs(m10 * m20 + m11 * m21 + m12 * m22) < 1e-13
        and m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20) > 0.5
    ):
        return None
    trace = m00 + m11 + m22
    choice, best = 0, m00
    if m11 > best:
        choice, best = 1, m11
    if m22 > best:
        choice, best = 2, m22
    if trace > best:
        choice = 3
    if choice == 0:
        x, y, z, w = 1 - trace + 2 * m00, m10 + m01, m20 + m02, m21 - m12
    elif choice == 1:
        x, y, z, w = m01 + m10, 1 - trace + 2 * m11, m21 + m12, m02 - m20
    elif choice == 2:
        x, y, z, w = m02 + m20, m12 + m21, 1 - trace + 2 * m22, m10 - m01
    else:
        x, y, z, w = m21 - m12, m02 - m20, m10 - m01, 1 + trace
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return np.array([x / norm, y / norm, z / norm, w / norm])


class _Quaternion:
    """What ``Rotation.from_matrix(m)`` is used for in metaworld: ``as_quat()``."""

    __slots__ = ("_quat",)

    def __init__(self, quat: np.ndarray) -> None:
        self._quat = quat

    def as_quat(self) -> np.ndarray:
        return self._quat


class _Rotation:
    """scipy's ``Rotation`` with a fast ``from_matrix`` for one rotation matrix."""

    @staticmethod
    def from_matrix(matrix: Any, **kwargs: Any) -> Any:
        if not kwargs and type(matrix) is np.ndarray and matrix.shape == (3, 3) and matrix.dtype == np.float64:
            quat = quat_from_matrix(matrix)
            if quat is not None:
                return _Quaternion(quat)
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(matrix, **kwargs)

    def __getattr__(self, name: str) -> Any:
        from scipy.spatial.transform import Rotation

        return getattr(Rotation, name)


# --- reward_utils and numpy as the task code calls them ------------------------------------------


_SCALARS = (float, int, np.float64)


def _reward_utils() -> types.ModuleType:
    from metaworld.utils import reward_utils

    fast = types.ModuleType(reward_utils.__name__)
    fast.__dict__.update(vars(reward_utils))
    original = reward_utils.tolerance
    long_tail_scales: dict[float, Any] = {}
    gaussian_scales: dict[float, Any] = {}

    def tolerance(
        x: Any,
        bounds: tuple[float, float] = (0.0, 0.0),
        margin: Any = 0.0,
        sigmoid: str = "gaussian",
        value_at_margin: float = 0.1,
    ) -> Any:
        # metaworld's tolerance for a Python or numpy float x, the same arithmetic in the same
        # order: Python floats for what numpy does as IEEE double on a 0-d array, numpy's own
        # functions for the transcendental ones (its exp is not the C library's everywhere).
        if (
            type(x) not in _SCALARS
            or type(margin) not in _SCALARS
            or sigmoid not in ("long_tail", "gaussian")
            or not 0 < value_at_margin < 1
        ):
            return original(x, bounds, margin, sigmoid, value_at_margin)
        lower, upper = bounds
        if lower > upper or margin < 0:
            return original(x, bounds, margin, sigmoid, value_at_margin)
        if lower <= x <= upper:
            return 1.0
        if margin == 0:
            return 0.0
        d = float(lower - x if x < lower else x - upper) / float(margin)
        if sigmoid == "long_tail":
            scale = long_tail_scales.get(value_at_margin)
            if scale is None:
                scale = long_tail_scales[value_at_margin] = float(np.sqrt(1 / value_at_margin - 1))
            # The power of a numpy scalar is C's pow(), not a product.
            return 1 / (math.pow(d * scale, 2.0) + 1)
        scale = gaussian_scales.get(value_at_margin)
        if scale is None:
            scale = gaussian_scales[value_at_margin] = float(np.sqrt(-2 * np.log(value_at_margin)))
        return float(np.exp(-0.5 * math.pow(d * scale, 2.0)))

    fast.tolerance = tolerance
    return fast


def _numpy() -> types.ModuleType:
    fast_linalg = types.ModuleType(np.linalg.__name__)
    fast_linalg.__dict__.update(vars(np.linalg))
    norm = np.linalg.norm
    sqrt, float64 = math.sqrt, np.float64

    def vector_norm(x: Any, ord: Any = None, axis: Any = None, keepdims: bool = False) -> Any:
        # numpy's own path for a float64 array (or number) and the default norm: ravel, dot, sqrt
        # (IEEE's, as C's), the result a numpy float64 as numpy's.
        if ord is None and axis is None and not keepdims:
            if type(x) is not np.ndarray:
                x = np.asarray(x)
            if x.dtype == np.float64:
                x = x.ravel(order="K")
                return float64(sqrt(x.dot(x)))
        return norm(x, ord=ord, axis=axis, keepdims=keepdims)

    fast_linalg.norm = vector_norm
    fast = types.ModuleType(np.__name__)
    fast.__dict__.update(vars(np))
    fast.linalg = fast_linalg
    return fast


@functools.cache
def replacements() -> dict[str, Any]:
    """What the task code's globals ``Rotation``, ``reward_utils`` and ``np`` become."""
    return {"Rotation": _Rotation(), "reward_utils": _reward_utils(), "np": _numpy()}
