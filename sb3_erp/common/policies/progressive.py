"""A BPNN grown task by task (``MultiTaskPPO.add_task``): the trained network as it was, plus one
new module per added task, as progressive networks add columns (Rusu et al. 2016).

The network the model was built with is kept as it is, a :class:`~sb3_erp.common.policies.bpnn.BPNN` (the
*base*). Added module ``j`` (global index ``j``, after the base's ``n0`` modules and the modules
added before it) is a :class:`~sb3_erp.common.policies.bpnn.BPNNModule` over ``j + 1`` modules: its
layer ``l`` receives laterals from layer ``l - 1`` of every module before it (or, with subset
laterals, the ``k`` before it), which train with its task. Nothing flows the other way unless
``backward`` is set: the earlier modules then receive laterals from the later ones too, separate
maps that start at exactly zero and train with the earlier task (backward transfer).

An earlier task's outputs are computed by exactly the operations they were before the addition:
without ``backward`` by the base (or the earlier added module) alone on its own part of the input;
with it, the later modules' terms are added after the earlier sum, so at the addition they add
exact zeros. Either way ``predict`` and values of every earlier task are unchanged, bit for bit.

Each module reads the first ``in_dims[...]`` entries of the input: the input's size when it was
made (a later task with larger observations grows the input at the end; earlier modules never
see the new entries).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import torch as th
from torch import nn

from sb3_erp.common.policies.bpnn import BPNN, BPNNModule, init_module


class ProgressiveBPNN(nn.Module):
    """The base BPNN and the modules added to it.

    :param base: the network as built (its tensors are kept, not copied).
    :param added_out_dims: output size of each added task's head.
    :param in_dims: input size read by the base, then by each added module.
    :param lateral: laterals into the added modules (the policy's ``lateral``: a one-task base has
        none of its own, yet its task is a source for the next).
    :param lateral_output: the added heads receive laterals too.
    :param backward: laterals from later modules into earlier ones (zero at the start, trained
        with the earlier task).
    :param head_gain: orthogonal gain of the added heads.
    :param lateral_gain: orthogonal gain of the laterals into the added modules.
    :param ortho_init: orthogonal initialisation of the added modules (else nn.Linear's).
    """

    def __init__(
        self,
        base: BPNN,
        added_out_dims: Sequence[int],
        in_dims: Sequence[int],
        lateral: bool = True,
        lateral_output: bool = True,
        backward: bool = False,
        head_gain: float = 1.0,
        lateral_gain: float = math.sqrt(2),
        ortho_init: bool = True,
    ) -> None:
        super().__init__()
        if len(in_dims) != 1 + len(added_out_dims):
            raise ValueError(
                f"one input size for the base and each added module, got {len(in_dims)} for {len(added_out_dims)}"
            )
        if list(in_dims) != sorted(in_dims):
            raise ValueError(f"the input only grows: sizes {list(in_dims)}")
        self.base = base
        self.hidden = list(base.hidden)
        self.n_initial = base.n_tasks
        self.out_dims = [*base.out_dims, *added_out_dims]
        self.n_tasks = len(self.out_dims)
        self.in_dims = list(in_dims)
        self.lateral = bool(lateral)
        self.lateral_output = self.lateral and bool(lateral_output)
        self.backward = bool(backward) and self.lateral
        self.activation = base.activation
        self.lateral_sources = base.lateral_sources
        self.lateral_rank = base.lateral_rank
        added = []
        for k, out_dim in enumerate(added_out_dims):
            index = self.n_initial + k
            sources = (
                None if base.lateral_sources is None else BPNN._sources(index, index + 1, min(base.lateral_sources, index))
            )
            added.append(
                BPNNModule(
                    index,
                    index + 1,
                    in_dims[1 + k],
                    self.hidden,
                    out_dim,
                    self.lateral,
                    self.lateral_output,
                    sources,
                    self.lateral_rank,
                )
            )
        self.added = nn.ModuleList(added)
        # Backward laterals: into layer l of module m from module j > m, one zero map each.
        self.backs = nn.ParameterDict()
        if self.backward:
            for j in range(self.n_initial, self.n_tasks):
                for m in range(j):
                    for layer in range(1, len(self.hidden) + 1):
                        if layer < len(self.hidden) or self.lateral_output:
                            width = self.out_dims[m] if layer == len(self.hidden) else self.hidden[layer]
                            self.backs[_back_key(m, j, layer)] = nn.Parameter(th.zeros(width, self.hidden[layer - 1]))
        with th.no_grad():
            for module in self.added:
                init_module(module, len(self.hidden), ortho_init, head_gain, lateral_gain)

    @property
    def task_modules(self) -> list[BPNNModule]:
        """Every module, in task order (the base's, then the added ones)."""
        return [*self.base.task_modules, *self.added]

    def module(self, task: int) -> BPNNModule:
        return self.base.task_modules[task] if task < self.n_initial else self.added[task - self.n_initial]

    def task_parameters(self, task: int) -> Iterator[nn.Parameter]:
        """The tensors that train with ``task``: its module (head and laterals into it included)
        and, with ``backward``, the laterals from later modules into it.

        :param task: task index.
        """
        yield from self.module(task).parameters()
        for j in range(max(task + 1, self.n_initial), self.n_tasks):
            for layer in range(len(self.hidden) + 1):
                key = _back_key(task, j, layer)
                if key in self.backs:
                    yield self.backs[key]

    def freeze_laterals(self, frozen: bool, optimizer: th.optim.Optimizer | None = None) -> None:
        """Mask (``True``) or unmask the lateral blocks' gradients of every module (see
        :meth:`BPNN.freeze_laterals`; backward laterals are not masked).

        :param frozen: whether laterals are frozen.
        :param optimizer: the optimizer, to refuse freezing laterals that have trained.
        """
        self.base.freeze_laterals(frozen, optimizer)
        for module in self.added:
            if frozen and optimizer is not None and not module.laterals_at_zero_moments(optimizer):
                raise RuntimeError(f"the laterals of module {module.index} have been trained: they cannot be frozen again")
            module._mask_laterals = frozen

    def reads(self, task: int) -> list[int]:
        """The modules ``task``'s outputs depend on, ``task`` first."""
        if self.backward:
            return [task] + [m for m in range(self.n_tasks) if m != task]
        if task < self.n_initial:
            return self.base.reads(task)
        return [task, *range(task)] if self.lateral else [task]

    # --- forward ---------------------------------------------------------------------------

    def _input(self, x: th.Tensor, task: int) -> th.Tensor:
        size = self.in_dims[0] if task < self.n_initial else self.in_dims[1 + task - self.n_initial]
        return x if x.shape[1] == size else x[:, :size].contiguous()

    def forward(self, x: th.Tensor, task: int) -> th.Tensor:
        """Output of ``task``'s head for a batch of inputs ``x`` of shape ``(batch, input size)``."""
        if not 0 <= task < self.n_tasks:
            raise ValueError(f"task {task} out of range for {self.n_tasks} tasks")
        if task < self.n_initial and not self.backward:
            return self.base(self._input(x, task), task)
        if not self.lateral:
            module = self.module(task)
            h = self._input(x, task)
            for w, b in zip(module.weights[:-1], module.biases[:-1]):
                h = self.activation(nn.functional.linear(h, w, b))
            return nn.functional.linear(h, module.weights[-1], module.biases[-1])
        last = self.n_tasks - 1 if self.backward else task
        hidden = self._hidden_states(x, last)
        return self._head(hidden, task)

    def _hidden_states(self, x: th.Tensor, last: int) -> list[list[th.Tensor]]:
        """Per hidden layer, the activations ``(batch, width)`` of modules ``0..last``."""
        base = self.base
        stacked = base._stacked()
        batch = x.shape[0]
        layers: list[list[th.Tensor]] = []
        for layer in range(len(self.hidden)):
            if layer == 0:
                w, b = stacked[0][:2]
                pre = list(th.matmul(self._input(x, 0), w.transpose(1, 2)) + b)
                pre += [
                    nn.functional.linear(self._input(x, j), self.module(j).weights[0], self.module(j).biases[0])
                    for j in range(self.n_initial, last + 1)
                ]
            else:
                previous = layers[-1]
                h_base = th.stack(previous[: self.n_initial])
                pre = list(_base_layer(stacked[layer], h_base, batch))
                for j in range(self.n_initial, last + 1):
                    pre.append(_module_layer(self.module(j), layer, th.cat(previous[: j + 1], dim=1), previous[j]))
                for key, back in self.backs.items():
                    m, j, at = _parse_back_key(key)
                    if at == layer and j <= last:
                        pre[m] = pre[m] + nn.functional.linear(previous[j], back)
            layers.append([self.activation(p) for p in pre])
        return layers

    def _head(self, layers: list[list[th.Tensor]], task: int) -> th.Tensor:
        module = self.module(task)
        head = len(self.hidden)
        h = layers[-1]
        if not self.lateral_output:
            out = nn.functional.linear(h[task], module.weights[-1], module.biases[-1])
        else:
            reach = self.n_initial if task < self.n_initial else task + 1
            out = _module_layer(module, head, th.cat(h[:reach], dim=1), h[task])
        for j in range(task + 1, len(h)):
            key = _back_key(task, j, head)
            if key in self.backs:
                out = out + nn.functional.linear(h[j], self.backs[key])
        return out


def _base_layer(entry: tuple[th.Tensor, ...], h: th.Tensor, batch: int) -> th.Tensor:
    """A hidden layer of the base's stacked modules, as :meth:`BPNN.forward` computes it."""
    h_all = h.transpose(0, 1).reshape(batch, -1)
    if len(entry) == 2:
        w, b = entry
        return th.matmul(h_all, w.transpose(1, 2)) + b
    w, b, down, up = entry
    lateral = th.matmul(th.matmul(h_all, down.transpose(1, 2)), up.transpose(1, 2))
    return th.matmul(h, w.transpose(1, 2)) + lateral + b


def _module_layer(module: BPNNModule, layer: int, inputs: th.Tensor, own: th.Tensor) -> th.Tensor:
    """One module's pre-activation of ``layer`` from the concatenated activations of the modules
    it reads (``inputs``, its own block at its index) and its own (``own``)."""
    weight, bias = module.weights[layer], module.biases[layer]
    if not module.fused[layer]:
        return nn.functional.linear(own, weight, bias)
    down, up = module.downs[layer], module.ups[layer]
    if down is not None and up is not None:
        return nn.functional.linear(own, weight, bias.sum(dim=0)) + nn.functional.linear(
            nn.functional.linear(inputs, down), up
        )
    return nn.functional.linear(inputs, weight, bias.sum(dim=0))


def _back_key(module: int, source: int, layer: int) -> str:
    return f"{module}_{source}_{layer}"


def _parse_back_key(key: str) -> tuple[int, int, int]:
    m, j, layer = key.split("_")
    return int(m), int(j), int(layer)
