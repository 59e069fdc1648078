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
        self.weights = nn.ParameterList([nn.Parameter(th.empty(sizes[i + 1], sizes[i])) for i in range(len(hidden))])
        self.biases = nn.ParameterList([nn.Parameter(th.zeros(sizes[i + 1])) for i in range(len(hidden))])
        has_laterals = lateral and others > 0
        # Lateral l feeds hidden layer l + 1 (0-based) from layer l of the other modules.
        self.lateral_weights = nn.ParameterList(
            [nn.Parameter(th.empty(others, sizes[i + 1], sizes[i])) for i in range(1, len(hidden))] if has_laterals else []
        )
        self.lateral_biases = nn.ParameterList(
            [nn.Parameter(th.zeros(others, sizes[i + 1])) for i in range(1, len(hidden))] if has_laterals else []
        )
        self.head = nn.Linear(sizes[-1], out_dim)
        self.head_lateral_weight = (
            nn.Parameter(th.empty(others, out_dim, sizes[-1])) if has_laterals and lateral_output else None
        )
        self.head_lateral_bias = nn.Parameter(th.zeros(others, out_dim)) if has_laterals and lateral_output else None

    def own_parameters(self) -> Iterator[nn.Parameter]:
        """The module's own layers and head (frozen laterals excluded)."""
        yield from self.weights
        yield from self.biases
        yield from self.head.parameters()

    def lateral_parameters(self) -> Iterator[nn.Parameter]:
        """The laterals coming into this module (hidden layers and head)."""
        yield from self.lateral_weights
        yield from self.lateral_biases
        if self.head_lateral_weight is not None:
            yield self.head_lateral_weight
            yield self.head_lateral_bias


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
        # others[m] lists the modules t != m in increasing order: the order of module m's laterals.
        others = th.tensor([[t for t in range(n_tasks) if t != m] for m in range(n_tasks)], dtype=th.long).reshape(n_tasks, -1)
        self.register_buffer("others", others, persistent=False)
        self._init_weights(ortho_init, head_gain, lateral_gain)

    def _init_weights(self, ortho_init: bool, head_gain: float, lateral_gain: float) -> None:
        def orthogonal(w: th.Tensor, gain: float) -> None:
            # A stacked lateral tensor holds one map per source module: initialise each alone.
            for matrix in w.data.reshape(-1, *w.shape[-2:]):
                nn.init.orthogonal_(matrix, gain=gain) if gain > 0 else nn.init.zeros_(matrix)

        for module in self.task_modules:
            for w in module.weights:
                if ortho_init:
                    orthogonal(w, math.sqrt(2))
                else:
                    nn.init.kaiming_uniform_(w, a=math.sqrt(5))
            if ortho_init:
                orthogonal(module.head.weight, head_gain)
                nn.init.zeros_(module.head.bias)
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

    def hidden_activations(self, x: th.Tensor) -> list[th.Tensor]:
        """Hidden activations of every module, one ``(n_tasks, batch, width)`` tensor per layer."""
        modules = self.task_modules
        w = th.stack([m.weights[0] for m in modules])
        b = th.stack([m.biases[0] for m in modules])
        h = self.activation(th.einsum("mij,bj->mbi", w, x) + b[:, None])
        layers = [h]
        for layer in range(1, len(self.hidden)):
            w = th.stack([m.weights[layer] for m in modules])
            b = th.stack([m.biases[layer] for m in modules])
            pre = th.einsum("mij,mbj->mbi", w, h) + b[:, None]
            if self.lateral:
                u = th.stack([m.lateral_weights[layer - 1] for m in modules])
                ub = th.stack([m.lateral_biases[layer - 1] for m in modules])
                pre = pre + th.einsum("mkij,mkbj->mbi", u, h[self.others]) + ub.sum(dim=1)[:, None]
            h = self.activation(pre)
            layers.append(h)
        return layers

    def _module_activation(self, x: th.Tensor, task: int) -> th.Tensor:
        """Last hidden layer of one module alone (no laterals, so no other module is needed)."""
        module = self.task_modules[task]
        h = x
        for w, b in zip(module.weights, module.biases):
            h = self.activation(nn.functional.linear(h, w, b))
        return h

    def head(self, last_hidden: th.Tensor, task: int) -> th.Tensor:
        """Output of ``task``'s head from the stacked last hidden layer ``(n_tasks, batch, width)``."""
        module = self.task_modules[task]
        out = module.head(last_hidden[task])
        if module.head_lateral_weight is not None:
            out = out + th.einsum("koj,kbj->bo", module.head_lateral_weight, last_hidden[self.others[task]])
            out = out + module.head_lateral_bias.sum(dim=0)
        return out

    def forward(self, x: th.Tensor, task: int) -> th.Tensor:
        """Output of ``task``'s head for a batch of inputs ``x`` of shape ``(batch, in_dim)``."""
        if not self.lateral:
            return self.task_modules[task].head(self._module_activation(x, task))
        return self.head(self.hidden_activations(x)[-1], task)
