"""Bidirectional progressive neural network (BPNN): one MLP module per task, linked both ways.

Hidden layer ``l`` of module ``m`` (the paper's Eq. 1)::

    h_l^(m) = f( W_l^(m) h_{l-1}^(m) + b_l^(m) + sum_{t != m} ( U_l^(m:t) h_{l-1}^(t) + b_l^(m:t) ) )

Every module receives the same input ``h_0 = x`` (the observation of the task being run), so the
first layer has no laterals: ``U_1^(m:t) x`` would only repeat what ``W_1^(m) x`` can already
express. Laterals start at the second hidden layer. The output head of task ``m`` is linear and,
when ``lateral_output=True`` (the default, as in progressive networks, Rusu et al. 2016), also
receives laterals from the last hidden layer of every other module; Eq. 1 indexes layers up to the
output layer ``L``, which we read as including it.

Parameters are stored per module (:class:`BPNNModule`), so freezing is a matter of
``requires_grad`` on whole tensors and an optimizer never holds state for a frozen entry of a
tensor that is partly trained. The forward pass stacks the modules' weights and computes every
layer of every module with two batched ``einsum`` calls, whatever the number of tasks.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import torch as th
from torch import nn


class BPNNModule(nn.Module):
    """The parameters of one task's module: its own layers, its head and the laterals coming into it.

    :param n_tasks: number of modules in the network (laterals come from the ``n_tasks - 1`` others).
    :param in_dim: input size (the observation's).
    :param hidden: hidden layer sizes.
    :param out_dim: size of this task's output head.
    :param lateral: whether the module has incoming laterals.
    :param lateral_output: whether the head has incoming laterals too (only with ``lateral``).
    """

    def __init__(
        self, n_tasks: int, in_dim: int, hidden: Sequence[int], out_dim: int, lateral: bool, lateral_output: bool
    ) -> None:
        super().__init__()
        sizes = [in_dim, *hidden]
        others = n_tasks - 1
        has_laterals = lateral and others > 0

        # Plain attributes rather than ParameterLists: a flat module tree keeps parameters() cheap
        # (SB3 walks it at every minibatch to clip gradients).
        def param(name: str, *shape: int) -> nn.Parameter:
            p = nn.Parameter(th.zeros(*shape))
            self.register_parameter(name, p)
            return p

        n_layers = len(hidden)
        self.weights = [param(f"weight{i}", sizes[i + 1], sizes[i]) for i in range(n_layers)]
        self.biases = [param(f"bias{i}", sizes[i + 1]) for i in range(n_layers)]
        # Lateral l feeds hidden layer l (0-based, l >= 1) from layer l - 1 of the other modules.
        self.lateral_weights = (
            [param(f"lateral_weight{i}", others, sizes[i + 1], sizes[i]) for i in range(1, n_layers)] if has_laterals else []
        )
        self.lateral_biases = (
            [param(f"lateral_bias{i}", others, sizes[i + 1]) for i in range(1, n_layers)] if has_laterals else []
        )
        self.head_weight = param("head_weight", out_dim, sizes[-1])
        self.head_bias = param("head_bias", out_dim)
        self.head_lateral_weight = (
            param("head_lateral_weight", others, out_dim, sizes[-1]) if has_laterals and lateral_output else None
        )
        self.head_lateral_bias = param("head_lateral_bias", others, out_dim) if has_laterals and lateral_output else None

    def own_parameters(self) -> Iterator[nn.Parameter]:
        """The module's own layers and head (frozen laterals excluded)."""
        yield from self.weights
        yield from self.biases
        yield self.head_weight
        yield self.head_bias

    def lateral_parameters(self) -> Iterator[nn.Parameter]:
        """The laterals coming into this module (hidden layers and head)."""
        yield from self.lateral_weights
        yield from self.lateral_biases
        if self.head_lateral_weight is not None:
            yield self.head_lateral_weight
            yield self.head_lateral_bias

    def fused(self, index: int) -> list[tuple[th.Tensor, th.Tensor]]:
        """This module's layers as ``(weight, bias)`` acting on every module's previous layer at once.

        Layer 0 acts on the input: ``(width, in_dim)``. Every later layer (and the head) acts on
        the concatenation of all modules' previous activations, in module order: its weight is
        ``(width, n_tasks * previous width)`` holding the own weight in block ``index`` and the
        laterals in the others, and its bias is the own bias plus the lateral biases (Eq. 1 sums
        them). Without laterals, the own weight and bias are returned unchanged.

        :param index: this module's position among the modules.
        """

        def row(own: th.Tensor, lateral: th.Tensor) -> th.Tensor:
            blocks = th.cat([lateral[:index], own[None], lateral[index:]])  # (n_tasks, out, in)
            return blocks.permute(1, 0, 2).reshape(own.shape[0], -1)

        layers = [(self.weights[0], self.biases[0])]
        for layer in range(1, len(self.weights)):
            if len(self.lateral_weights):
                w = row(self.weights[layer], self.lateral_weights[layer - 1])
                layers.append((w, self.biases[layer] + self.lateral_biases[layer - 1].sum(dim=0)))
            else:
                layers.append((self.weights[layer], self.biases[layer]))
        if self.head_lateral_weight is not None:
            layers.append(
                (row(self.head_weight, self.head_lateral_weight), self.head_bias + self.head_lateral_bias.sum(dim=0))
            )
        else:
            layers.append((self.head_weight, self.head_bias))
        return layers


class BPNN(nn.Module):
    """A set of per-task MLP modules with bidirectional lateral connections.

    :param n_tasks: number of tasks (modules).
    :param in_dim: input size, shared by all modules.
    :param hidden: hidden layer sizes of every module (the paper: ``[2, 2, 2]``).
    :param out_dims: output size of each task's head.
    :param activation_fn: activation class (the paper: ``nn.Tanh``).
    :param lateral: with ``False`` the modules are independent MLPs (the RANDOM-MLP baseline).
    :param lateral_output: whether heads receive laterals from the other modules' last hidden layer.
    :param ortho_init: orthogonal initialisation as SB3's (hidden gain ``sqrt(2)``, biases zero).
    :param head_gain: orthogonal gain of the heads (SB3: 0.01 for the actor, 1 for the critic).
    :param lateral_gain: orthogonal gain of every lateral map; 0 starts the laterals at zero.
    """

    def __init__(
        self,
        n_tasks: int,
        in_dim: int,
        hidden: Sequence[int],
        out_dims: Sequence[int],
        activation_fn: type[nn.Module] = nn.Tanh,
        lateral: bool = True,
        lateral_output: bool = True,
        ortho_init: bool = True,
        head_gain: float = 1.0,
        lateral_gain: float = math.sqrt(2),
    ) -> None:
        super().__init__()
        if n_tasks < 1:
            raise ValueError(f"n_tasks must be >= 1, got {n_tasks}")
        if len(out_dims) != n_tasks:
            raise ValueError(f"got {len(out_dims)} output sizes for {n_tasks} tasks")
        if len(hidden) < 1:
            raise ValueError("a BPNN needs at least one hidden layer")
        self.n_tasks = n_tasks
        self.hidden = list(hidden)
        self.out_dims = list(out_dims)
        self.lateral = lateral and n_tasks > 1
        self.lateral_output = lateral_output and self.lateral
        self.activation = activation_fn()
        self.task_modules = nn.ModuleList(
            BPNNModule(n_tasks, in_dim, hidden, out_dim, self.lateral, self.lateral_output) for out_dim in out_dims
        )
        self._init_weights(ortho_init, head_gain, lateral_gain)
        self._module_params = [list(m.parameters()) for m in self.task_modules]
        self._cache: dict[int, tuple[tuple, list[tuple[th.Tensor, th.Tensor]]]] = {}
        self._stacked_cache: tuple[tuple, list[tuple[th.Tensor, th.Tensor]]] | None = None

    def _init_weights(self, ortho_init: bool, head_gain: float, lateral_gain: float) -> None:
        def orthogonal(w: th.Tensor, gain: float) -> None:
            # A stacked lateral tensor holds one map per source module: initialise each alone.
            for matrix in w.data.reshape(-1, *w.shape[-2:]):
                nn.init.orthogonal_(matrix, gain=gain) if gain > 0 else nn.init.zeros_(matrix)

        for module in self.task_modules:
            for w in [*module.weights, module.head_weight]:
                if ortho_init:
                    orthogonal(w, head_gain if w is module.head_weight else math.sqrt(2))
                else:
                    nn.init.kaiming_uniform_(w, a=math.sqrt(5))  # nn.Linear's default
            for w in module.lateral_weights:
                orthogonal(w, lateral_gain)
            if module.head_lateral_weight is not None:
                # On the head's scale, so a small initial actor output stays small.
                orthogonal(module.head_lateral_weight, head_gain if lateral_gain > 0 else 0.0)

    def task_parameters(self, task: int, laterals: bool = True) -> Iterator[nn.Parameter]:
        """Parameters that train with ``task``: its module, its head and (optionally) the laterals into it.

        :param task: task index.
        :param laterals: include the laterals coming into the task's module.
        """
        module = self.task_modules[task]
        yield from module.own_parameters()
        if laterals:
            yield from module.lateral_parameters()

    def _fused_module(self, index: int) -> list[tuple[th.Tensor, th.Tensor]]:
        """Module ``index``'s fused layers, rebuilt only when autograd needs them or they changed.

        A module that is frozen (or any module under ``no_grad``) gets its fused tensors from a
        cache keyed on its parameters' versions: every in-place update (an optimizer step,
        ``load_state_dict``) bumps a version, so a stale entry can never be used.
        """
        params = self._module_params[index]
        if th.is_grad_enabled() and any(p.requires_grad for p in params):
            return self.task_modules[index].fused(index)
        key = tuple((p._version, p.data_ptr()) for p in params)
        cached = self._cache.get(index)
        if cached is None or cached[0] != key:
            with th.no_grad():
                cached = (key, self.task_modules[index].fused(index))
            self._cache[index] = cached
        return cached[1]

    def _stacked(self) -> tuple[list[tuple[th.Tensor, th.Tensor]], list[list[tuple[th.Tensor, th.Tensor]]]]:
        """Hidden layers of all modules stacked per layer, and each module's fused layers."""
        fused = [self._fused_module(m) for m in range(self.n_tasks)]
        if all(self._cache.get(m, (None, None))[1] is f for m, f in enumerate(fused)):
            # Nothing rebuilt for autograd: the stacked tensors of the cached modules are reusable.
            key = tuple(id(f) for f in fused)
            if self._stacked_cache is None or self._stacked_cache[0] != key:
                self._stacked_cache = (key, self._stack(fused))
            return self._stacked_cache[1], fused
        return self._stack(fused), fused

    def _stack(self, fused: list[list[tuple[th.Tensor, th.Tensor]]]) -> list[tuple[th.Tensor, th.Tensor]]:
        return [
            (th.stack([f[layer][0] for f in fused]), th.stack([f[layer][1] for f in fused])[:, None])
            for layer in range(len(self.hidden))
        ]

    def _hidden(self, x: th.Tensor, stacked: list[tuple[th.Tensor, th.Tensor]]) -> list[th.Tensor]:
        """Hidden activations of every module, one ``(n_tasks, batch, width)`` tensor per layer."""
        batch = x.shape[0]
        w, b = stacked[0]
        h = self.activation(th.matmul(x, w.transpose(1, 2)) + b)
        layers = [h]
        for w, b in stacked[1:]:
            # (n_tasks, batch, width) -> (batch, n_tasks * width): every module's input, laterals included.
            h_all = h.transpose(0, 1).reshape(batch, -1)
            h = self.activation(th.matmul(h_all, w.transpose(1, 2)) + b)
            layers.append(h)
        return layers

    def forward(self, x: th.Tensor, task: int) -> th.Tensor:
        """Output of ``task``'s head for a batch of inputs ``x`` of shape ``(batch, in_dim)``."""
        if not self.lateral:
            h = x
            layers = self._fused_module(task)
            for w, b in layers[:-1]:
                h = self.activation(nn.functional.linear(h, w, b))
            return nn.functional.linear(h, *layers[-1])
        stacked, fused = self._stacked()
        last = self._hidden(x, stacked)[-1]
        head_w, head_b = fused[task][-1]
        if self.lateral_output:
            return nn.functional.linear(last.transpose(0, 1).reshape(x.shape[0], -1), head_w, head_b)
        return nn.functional.linear(last[task], head_w, head_b)
