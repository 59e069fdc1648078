"""The fused path's arithmetic: stacked dense and factored layers, forward and backward, in numpy."""

from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch as th

if TYPE_CHECKING:
    pass

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def _intel_cpu() -> bool:
    """Whether this machine's CPU is Intel's (``/proc/cpuinfo``'s vendor; ``False`` where unknown)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as cpuinfo:
            return any(line.startswith("vendor_id") and "GenuineIntel" in line for line in cpuinfo)
    except OSError:
        return False


#: Right-hand matrices of at least this many entries are multiplied through torch's BLAS. torch's
#: CPU wheels link MKL, whose float32 GEMM beats numpy's OpenBLAS on Intel CPUs when the weights
#: are large (640 x 640 at batch 8: 291 against 489 us; ``docs/DESIGN.md``) and loses to numpy's
#: lower call overhead when they are small (128 x 128 at batch 8: 11 against 6 us). MKL runs its
#: generic kernels on other CPUs, up to half OpenBLAS's speed on an AMD EPYC (256 x 256 at batch
#: 250: 601 against 277 us) and never faster, so there every product stays numpy's. The paper's
#: modules stay far below it, so their results are numpy's, bit for bit, on any CPU.
TORCH_MATMUL_MIN = 256 * 256 if _intel_cpu() else sys.maxsize


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.matmul(a, b)`` of float32 arrays, through torch when ``b`` is large
    (:data:`TORCH_MATMUL_MIN`); the two agree to float32 rounding.

    :param a: ``(..., m, k)``.
    :param b: ``(..., k, n)``.
    """
    if b.shape[-2] * b.shape[-1] < TORCH_MATMUL_MIN:
        return np.matmul(a, b)
    return th.matmul(th.from_numpy(a), th.from_numpy(b)).numpy()


class Factored(NamedTuple):
    """A stacked layer with low-rank laterals (``lateral_rank``): ``down`` ``(2, K p, K r)`` holds
    every stacked module's ``B`` (column block ``i``: module ``i``'s rows over its sources' input
    blocks; its own and absent sources' blocks are zeros) and ``mix`` ``(2, K, p + r, w)`` each
    module's own ``W^T`` above its ``A^T``: module ``i``'s pre-activation is ``[h_i, z_i] @
    mix[:, i]`` with ``z = h @ down``. A head has ``K = 1`` and reads the block ``own`` of ``h``
    (the task's); hidden layers have ``own=None`` (module ``i`` reads block ``i``)."""

    down: np.ndarray
    mix: np.ndarray
    own: int | None


def take(values: np.ndarray, labels: Any) -> Any:
    """``values[labels]`` for a dense label array, or for each array of a :class:`Factored` one."""
    if isinstance(labels, Factored):
        return Factored(values[labels.down], values[labels.mix], labels.own)
    return values[labels]


def factored_forward(h: np.ndarray, layer: Factored) -> tuple[np.ndarray, np.ndarray]:
    """Pre-activation ``(2, batch, K w)`` of a :class:`Factored` layer, and its modules' inputs
    ``[h_i, z_i]`` ``(2, K, batch, p + r)`` (what the backward needs).

    :param h: the layer's input ``(2, batch, K_in p)``.
    :param layer: the layer's arrays.
    """
    z = matmul(h, layer.down)
    two, batch, _ = h.shape
    k = layer.mix.shape[1]
    r = z.shape[2] // k
    p = layer.mix.shape[2] - r
    if layer.own is None:
        inputs = np.concatenate([h.reshape(two, batch, k, p), z.reshape(two, batch, k, r)], axis=3).transpose(0, 2, 1, 3)
    else:
        inputs = np.concatenate([h[:, :, layer.own * p : (layer.own + 1) * p], z], axis=2)[:, None]
    out = matmul(inputs, layer.mix)  # (2, K, batch, w)
    return out.transpose(0, 2, 1, 3).reshape(two, batch, -1), inputs


def factored_backward(
    grad: np.ndarray, h: np.ndarray, inputs: np.ndarray, layer: Factored, module: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The gradients of stacked ``module``'s ``mix`` block ``(2, p + r, w)`` and ``down`` column
    block ``(2, K_in p, r)``, and the gradient at the layer's input ``(2, batch, K_in p)``.

    :param grad: the loss's gradient at the layer's pre-activation ``(2, batch, K w)``.
    :param h: the layer's input.
    :param inputs: :func:`factored_forward`'s second output.
    :param layer: the layer's arrays.
    :param module: the trained module's position among the layer's ``K`` (0 for a head).
    """
    two, batch, _ = grad.shape
    k, width = layer.mix.shape[1], layer.mix.shape[3]
    r = layer.down.shape[2] // k
    p = layer.mix.shape[2] - r
    g = grad.reshape(two, batch, k, width).transpose(0, 2, 1, 3)
    d_mix = matmul(inputs[:, module].transpose(0, 2, 1), np.ascontiguousarray(g[:, module]))
    d_inputs = matmul(g, layer.mix.transpose(0, 1, 3, 2))  # (2, K, batch, p + r)
    dz = d_inputs[..., p:].transpose(0, 2, 1, 3).reshape(two, batch, k * r)
    d_down = matmul(h.transpose(0, 2, 1), np.ascontiguousarray(dz[:, :, module * r : (module + 1) * r]))
    dh = matmul(dz, layer.down.transpose(0, 2, 1))
    if layer.own is None:
        dh += d_inputs[..., :p].transpose(0, 2, 1, 3).reshape(two, batch, k * p)
    else:
        dh[:, :, layer.own * p : (layer.own + 1) * p] += d_inputs[:, 0, :, :p]
    return d_mix, d_down, dh


def head_forward(
    h: np.ndarray,
    weight: np.ndarray | Factored,
    bias: np.ndarray,
    inputs: dict[int, np.ndarray] | None = None,
    layer: int = -1,
) -> np.ndarray:
    """A stacked head's output ``(2, batch, out)`` on the last hidden layer ``h``.

    :param h: the last hidden layer ``(2, batch, width)``.
    :param weight: the head's ``(2, width, out)`` weights, or its :class:`Factored` arrays.
    :param bias: its ``(2, out)`` biases.
    :param inputs: if given and the head is :class:`Factored`, its modules' inputs go in under ``layer``.
    :param layer: the head's index among the layers.
    """
    if isinstance(weight, Factored):
        out, head_inputs = factored_forward(h, weight)
        if inputs is not None:
            inputs[layer] = head_inputs
        np.add(out, bias[:, None, :], out=out)
        return out
    return matmul(h, weight) + bias[:, None, :]


def dense_forward(
    weights: list[Any],
    biases: list[np.ndarray],
    x: np.ndarray,
    activations: list[np.ndarray] | None = None,
    inputs: dict[int, np.ndarray] | None = None,
) -> np.ndarray:
    """Output ``(2, batch, action_dim)`` of the stacked network: actor means in ``[0]``, values in ``[1, :, 0]``.

    :param weights: the layers' ``(2, in, out)`` weights (:meth:`Layout.dense`), or :class:`Factored` arrays.
    :param biases: the layers' ``(2, out)`` biases.
    :param x: float32 inputs ``(batch, in_dim)``.
    :param activations: if given, every hidden layer's activations are appended to it.
    :param inputs: if given, the modules' inputs of every :class:`Factored` layer, by layer.
    """
    h = hidden_forward(weights[:-1], biases[:-1], x, activations, inputs)
    return head_forward(h, weights[-1], biases[-1], inputs, len(weights) - 1)


def hidden_forward(
    weights: list[Any],
    biases: list[np.ndarray],
    x: np.ndarray,
    activations: list[np.ndarray] | None = None,
    inputs: dict[int, np.ndarray] | None = None,
) -> np.ndarray:
    """The last hidden layer ``(2, batch, width)`` of the stacked network's hidden ``weights``.

    :param weights: the hidden layers' ``(2, in, out)`` weights, or :class:`Factored` arrays.
    :param biases: their ``(2, out)`` biases.
    :param x: float32 inputs ``(batch, in_dim)``, or ``(2, batch, in_dim)``.
    :param activations: if given, every hidden layer's activations are appended to it.
    :param inputs: if given, the modules' inputs of every :class:`Factored` layer, by layer.
    """
    h = x
    for layer, (w, b) in enumerate(zip(weights, biases)):
        if isinstance(w, Factored):
            h, layer_inputs = factored_forward(h, w)
            if inputs is not None:
                inputs[layer] = layer_inputs
        else:
            h = matmul(h, w)
        np.add(h, b[:, None, :], out=h)  # in place: the same sums and tanh as np.tanh(h @ w + b)
        np.tanh(h, out=h)
        if activations is not None:
            activations.append(h)
    return h


def tanh_slope(h: np.ndarray) -> np.ndarray:
    """``1 - h * h``, tanh's derivative at the activations ``h``, in one new array."""
    slope = np.multiply(h, h)
    return np.subtract(1.0, slope, out=slope)
