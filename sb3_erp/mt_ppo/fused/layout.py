"""Where each trainable entry of the policy sits in the fused path's stacked arrays (segments and layouts)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_erp.mt_ppo.fused.kernels import Factored, take

if TYPE_CHECKING:
    from sb3_erp.common.policies.bpnn_policy import BPNNPolicy


@dataclass
class Segment:
    """Where one dense layer's trainable entries sit in the flat vector."""

    layer: int
    rows: slice
    cols: slice
    weight: slice
    bias: slice
    weight_shape: tuple[int, ...]
    bias_shape: tuple[int, ...]
    #: A :class:`Factored` layer: the trained module's position among its ``K`` (its ``mix``
    #: block is ``weight``), and where its ``down`` columns sit (flat slice, columns, shape).
    module: int | None = None
    down: slice | None = None
    down_cols: slice | None = None
    down_shape: tuple[int, ...] | None = None


class Layout:
    """Index maps between the policy's tensors, the dense stacked network and the flat vector.

    Every policy parameter element has a label (its position in the concatenation of all
    parameters); label ``n`` (one past the end) is a structural zero. Dense weights and biases
    are label arrays, gathered from the concatenation once per update.

    Modules are stacked in one of two orders. *Task first* (the default): the task's module is
    column block 0, the others follow. *Canonical*: modules in task order whatever the task, so
    the hidden layers are the same arrays for every task (``shared`` passes them between the
    tasks' layouts) and only the heads differ: what batched evaluation needs to run every task in
    one forward, and what keeps many tasks' layouts small. The two orders compute the same network;
    their sums run in different orders, so results agree to float32 rounding.

    With low-rank laterals (``lateral_rank``) the layers that have laterals are :class:`Factored`
    label arrays: the modules' own weights act block by block and the laterals through each
    module's rank-``r`` projection, so no ``K p x K w`` matrix is formed.

    :param policy: the policy.
    :param task: the task whose head, trainable entries and segments the layout holds.
    :param canonical: stack modules in task order rather than the task's first.
    :param shared: canonical hidden-layer label arrays built by another task's layout, reused.
    """

    def __init__(
        self,
        policy: BPNNPolicy,
        task: int,
        canonical: bool = False,
        shared: list[tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> None:
        params = list(policy.parameters())
        self.params = params
        offsets = np.cumsum([0] + [p.numel() for p in params])
        self.offsets = offsets
        self.zero = int(offsets[-1])
        # Labels index the concatenation; int32 halves the index maps of many wide modules.
        self._index_type = np.int32 if self.zero < 2**31 - 1 else np.int64
        self._where = {id(p): i for i, p in enumerate(params)}
        label, index_type = self._label, self._index_type
        nets = (policy.actor, policy.critic)
        order = self._stack_order(nets[0], task, canonical)
        #: The task's column block in the stacked hidden layers.
        position = order.index(task)
        self.canonical = canonical and nets[0].lateral
        hidden = nets[0].hidden
        self.task = task
        self.action_dim = nets[0].out_dims[task]  # the head's width: means, or logits
        #: A categorical head (Discrete actions, stored as one column) rather than a Gaussian one.
        self.discrete = isinstance(policy.action_spaces[task], spaces.Discrete)
        self.action_columns = 1 if self.discrete else self.action_dim
        self.in_dim = nets[0].task_modules[0].weights[0].shape[1]
        self.weights: list[np.ndarray] = []
        self.biases: list[np.ndarray] = []
        for layer in range(len(hidden) + 1):
            head = layer == len(hidden)
            if not head and shared is not None and self.canonical:
                self.weights.append(shared[layer][0])
                self.biases.append(shared[layer][1])
                continue
            if nets[0].task_modules[task].low_rank(layer):
                w_idx, b_idx = self._factored_labels(nets, order, task, layer, label, index_type)
            else:
                w_idx, b_idx = self._layer_labels(nets, order, task, layer, label, index_type)
            self.weights.append(w_idx)
            self.biases.append(b_idx)
        labels, start = self._trained_segments(hidden, position)
        log_std = label(policy.log_stds[task])
        labels.append(log_std.ravel())
        self.log_std = slice(start, start + log_std.size)
        self.labels = np.concatenate(labels)
        self._check_coverage(policy, task, nets)

    def _label(self, p: th.Tensor) -> np.ndarray:
        """``p``'s entries as indices into the concatenation of every parameter, in ``p``'s shape."""
        i = self._where[id(p)]
        return np.arange(self.offsets[i], self.offsets[i + 1], dtype=self._index_type).reshape(tuple(p.shape))

    @staticmethod
    def _stack_order(actor: Any, task: int, canonical: bool) -> list[int]:
        """The modules stacked for ``task``, in column-block order."""
        # Without laterals only the task's own module reaches its outputs: the other modules are
        # left out of the stacked network instead of sitting in it as blocks of zeros.
        if not actor.lateral:
            return [task]
        if canonical:
            return list(range(actor.n_tasks))
        # Every other module, or with subset laterals those the task's outputs read (BPNN.reads).
        return actor.reads(task)

    def _trained_segments(self, hidden: list[int], position: int) -> tuple[list[np.ndarray], int]:
        """The trained module's entries of every stacked layer, as :class:`Segment` s (column block
        ``position``; its inputs are every row where it has laterals); their labels, and where the
        log-std's entries start."""
        labels: list[np.ndarray] = []
        self.segments: list[Segment] = []
        start = 0
        for layer, (w_idx, b_idx) in enumerate(zip(self.weights, self.biases)):
            head = layer == len(hidden)
            if isinstance(w_idx, Factored):
                start = self._factored_segment(layer, w_idx, b_idx, None if head else position, labels, start)
                continue
            fused = b_idx.shape[2] > 1
            previous = self.in_dim if layer == 0 else hidden[layer - 1]
            rows = slice(None) if layer == 0 or fused else slice(position * previous, (position + 1) * previous)
            cols = slice(None) if head else slice(position * hidden[layer], (position + 1) * hidden[layer])
            w_part, b_part = w_idx[:, rows, cols], b_idx[:, cols, :]
            labels += [w_part.ravel(), b_part.ravel()]
            weight = slice(start, start + w_part.size)
            bias = slice(weight.stop, weight.stop + b_part.size)
            start = bias.stop
            self.segments.append(Segment(layer, rows, cols, weight, bias, w_part.shape, b_part.shape))
        return labels, start

    def _check_coverage(self, policy: BPNNPolicy, task: int, nets: tuple[Any, Any]) -> None:
        """Check that the segments cover ``task``'s trainable entries exactly once, and build the
        masks of what trains in the main loop and in the jumpstart (laterals frozen)."""
        lateral = np.zeros(self.zero + 1, dtype=bool)
        #: Entries of lateral blocks from modules outside a module's sources (subset laterals):
        #: masked zeros that are neither stacked nor trained.
        absent = np.zeros(self.zero + 1, dtype=bool)
        for net in nets:
            for module in net.task_modules:
                for layer in range(len(module.fused)):
                    for p, own, present in module.lateral_parts(layer):
                        entries = self._label(p)
                        lateral[entries[own.numpy() == 0]] = True
                        if present is not None:
                            absent[entries[present.numpy() == 0]] = True
        real = self.labels != self.zero
        trainable = list(policy.trainable_parameters(task))
        expected = np.concatenate([self._label(p).ravel() for p in trainable])
        expected = expected[~absent[expected]]
        if sorted(self.labels[real].tolist()) != sorted(expected.tolist()):
            raise AssertionError("fused update layout does not cover the trainable parameters exactly once")
        self.trainable = trainable
        self.real = real
        self.mask_main = real.astype(np.float32)
        self.mask_jumpstart = (real & ~lateral[self.labels]).astype(np.float32)

    def _layer_labels(
        self,
        nets: tuple[Any, Any],
        order: list[int],
        task: int,
        layer: int,
        label: Callable[[th.Tensor], np.ndarray],
        index_type: type[np.integer],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Label arrays of one stacked layer (the head: ``task``'s), modules in ``order``."""
        hidden, in_dim = nets[0].hidden, self.in_dim
        head = layer == len(hidden)
        fused = nets[0].task_modules[task].fused[layer]
        previous = in_dim if layer == 0 else hidden[layer - 1]
        n_in = in_dim if layer == 0 else len(order) * previous
        n_out = self.action_dim if head else len(order) * hidden[layer]
        w_idx = np.full((2, n_in, n_out), self.zero, dtype=index_type)
        b_idx = np.full((2, n_out, nets[0].n_tasks if fused else 1), self.zero, dtype=index_type)
        for n, net in enumerate(nets):
            for i, m in enumerate(order):
                if head and m != task:
                    continue
                module = net.task_modules[m]
                w, b = label(module.weights[layer]), label(module.biases[layer])
                width = w.shape[0]
                cols = slice(0, width) if head else slice(i * width, (i + 1) * width)
                if layer == 0:
                    w_idx[n, :, cols] = w.T
                elif fused:
                    for j, s in enumerate(order):
                        if s == m or s in module.sources:  # other blocks stay structural zeros
                            w_idx[n, j * previous : (j + 1) * previous, cols] = w[:, s * previous : (s + 1) * previous].T
                else:
                    w_idx[n, i * previous : (i + 1) * previous, cols] = w.T
                b_idx[n, cols, :] = self._bias_rows(module, b) if fused else b[:, None]
        return w_idx, b_idx

    def _bias_rows(self, module: Any, b: np.ndarray) -> np.ndarray:
        """A lateral layer's bias labels ``b`` ``(n_tasks, width)`` as ``(width, n_tasks)`` rows,
        the rows of modules that send ``module`` no laterals as structural zeros."""
        if not module.subset:
            return b.T
        rows = b.T.copy()
        rows[:, [t for t in range(module.n_tasks) if t != module.index and t not in module.sources]] = self.zero
        return rows

    def _factored_segment(
        self, layer: int, w_idx: Factored, b_idx: np.ndarray, position: int | None, labels: list[np.ndarray], start: int
    ) -> int:
        """Append the segment of a :class:`Factored` layer (the trained module's ``mix`` block, its
        biases and ``down`` columns, in that order) and its labels; where the next one starts.

        :param position: the trained module's column block (``None``: a head).
        """
        module = 0 if position is None else position
        r = w_idx.down.shape[2] // w_idx.mix.shape[1]
        width = w_idx.mix.shape[3]
        cols = slice(None) if position is None else slice(position * width, (position + 1) * width)
        down_cols = slice(module * r, (module + 1) * r)
        m_part, b_part, d_part = w_idx.mix[:, module], b_idx[:, cols, :], w_idx.down[:, :, down_cols]
        labels += [m_part.ravel(), b_part.ravel(), d_part.ravel()]
        weight = slice(start, start + m_part.size)
        bias = slice(weight.stop, weight.stop + b_part.size)
        down = slice(bias.stop, bias.stop + d_part.size)
        shapes = (m_part.shape, b_part.shape)
        self.segments.append(Segment(layer, slice(None), cols, weight, bias, *shapes, module, down, down_cols, d_part.shape))
        return down.stop

    def _factored_labels(
        self,
        nets: tuple[Any, Any],
        order: list[int],
        task: int,
        layer: int,
        label: Callable[[th.Tensor], np.ndarray],
        index_type: type[np.integer],
    ) -> tuple[Factored, np.ndarray]:
        """Label arrays of one :class:`Factored` layer (the head: ``task``'s), modules in ``order``."""
        hidden = nets[0].hidden
        head = layer == len(hidden)
        previous = hidden[layer - 1]
        outputs = [task] if head else order
        r = int(nets[0].lateral_rank)
        width = self.action_dim if head else hidden[layer]
        n_tasks = nets[0].n_tasks
        down = np.full((2, len(order) * previous, len(outputs) * r), self.zero, dtype=index_type)
        mix = np.full((2, len(outputs), previous + r, width), self.zero, dtype=index_type)
        b_idx = np.full((2, len(outputs) * width, n_tasks), self.zero, dtype=index_type)
        for n, net in enumerate(nets):
            for i, m in enumerate(outputs):
                module = net.task_modules[m]
                d = label(module.downs[layer])
                for j, s in enumerate(order):
                    if s in module.sources:  # its own and absent blocks stay structural zeros
                        block = d[:, module._block(layer, s)].T
                        down[n, j * previous : (j + 1) * previous, i * r : (i + 1) * r] = block
                own = label(module.weights[layer])
                units = own.shape[0]  # the critic's head has one, the actor's the action's size
                mix[n, i, :previous, :units] = own.T
                mix[n, i, previous:, :units] = label(module.ups[layer]).T
                b_idx[n, i * width : i * width + units, :] = self._bias_rows(module, label(module.biases[layer]))
        return Factored(down, mix, order.index(task) if head else None), b_idx

    def dense(self, values: np.ndarray) -> tuple[list[Any], list[np.ndarray]]:
        """The stacked network's weights and biases from :meth:`gather`'s concatenation of the parameters."""
        return [take(values, w) for w in self.weights], [values[b].sum(axis=2) for b in self.biases]

    def gather(self, tensors: list[th.Tensor | None]) -> np.ndarray:
        """Concatenation of one tensor per parameter (``None``: zeros), plus the structural zero."""
        parts = [
            np.zeros(p.numel(), dtype=np.float32) if t is None else t.detach().numpy().reshape(-1)
            for p, t in zip(self.params, tensors)
        ]
        return np.concatenate([*parts, np.zeros(1, dtype=np.float32)])

    def scatter(self, flat: np.ndarray, into: list[th.Tensor]) -> None:
        """Write the flat vector's entries into one tensor per trainable parameter."""
        full = np.zeros(self.zero + 1, dtype=np.float32)
        full[self.labels[self.real]] = flat[self.real]
        with th.no_grad():
            for p, tensor in zip(self.trainable, into):
                i = self._where[id(p)]
                tensor.copy_(th.from_numpy(full[self.offsets[i] : self.offsets[i + 1]]).view_as(tensor))
