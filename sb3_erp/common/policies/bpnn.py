"""Bidirectional progressive neural network (BPNN): one MLP module per task, linked both ways.

Hidden layer ``l`` of module ``m`` (the paper's Eq. 1)::

    h_l^(m) = f( W_l^(m) h_{l-1}^(m) + b_l^(m) + sum_{t != m} ( U_l^(m:t) h_{l-1}^(t) + b_l^(m:t) ) )

Every module receives the same input ``h_0 = x`` (the observation of the task being run), so the
first layer has no laterals: ``U_1^(m:t) x`` would only repeat what ``W_1^(m) x`` can already
express. Laterals start at the second hidden layer. The output head of task ``m`` is linear and,
when ``lateral_output=True`` (the default, as in progressive networks, Rusu et al. 2016), also
receives laterals from the last hidden layer of every other module; Eq. 1 indexes layers up to the
output layer ``L``, which we read as including it.

Storage: each module holds, for every layer that has laterals, **one** weight tensor of shape
``(width, n_tasks * previous width)`` whose block ``t`` is ``U^(m:t)`` and whose block ``m`` is the
own ``W^(m)``, and one bias tensor of shape ``(n_tasks, width)`` whose row ``t`` is ``b^(m:t)`` and
row ``m`` the own bias (:meth:`BPNNModule.own_weight` and friends give the blocks as views). So:

* a module's tensors are exactly what trains with its task (its layers and the laterals coming
  into it), and freezing the other tasks is ``requires_grad`` on whole tensors;
* a layer of every module is one ``matmul`` of the stacked rows with the concatenation of all
  modules' previous activations, whatever the number of tasks, with nothing to assemble per call;
* freezing only the laterals (the paper's jumpstart) masks their blocks' gradients to zero. Adam's
  moments of those entries then stay exactly zero, so they cannot move; :meth:`BPNN.freeze_laterals`
  refuses when they are not zero (laterals trained before), where masking would not be enough.

Subset laterals (``lateral_sources=k``, off by default): module ``m`` receives laterals from the
``k`` modules before it in task order, cyclically (``m-1, ..., m-k`` mod ``n_tasks``), instead of
from every other module. The other blocks stay in the tensors as exact zeros whose gradients are
masked for good, so the storage and the SB3 (torch) path are unchanged; what shrinks is what a
task's output depends on, which the fused path exploits (:mod:`sb3_erp.mt_ppo.fused.update`
stacks only those modules): with ``L`` layers that have laterals, task ``m`` reads at most
``1 + L k`` modules whatever ``n_tasks`` is.

Low-rank laterals (``lateral_rank=r``, off by default): the laterals into a layer of module ``m``
are one map of rank ``r``, ``sum_t U^(m:t) h^(t) = A^(m) (B^(m) [h^(t)]_t)``: ``B^(m)``, of shape
``(r, n_tasks * previous width)``, projects the concatenation of the source modules' previous
layer to ``r`` values once, and ``A^(m)``, ``(width, r)``, expands them into the layer, as
progressive networks' adapters reduce the dimension of their lateral inputs (Rusu et al. 2016,
without the adapter's non-linearity, so that ``U^(m:t) = A^(m) B^(m:t)`` is Eq. 1's linear
lateral restricted to rank ``r``). Both belong to the target module ``m`` (they train with its
task only, like full laterals); the own block of ``B^(m)`` and the blocks of modules outside
:attr:`BPNNModule.sources` are zeros whose gradients are masked for good. Such a layer stores its
own ``W^(m)`` alone in the weight tensor and ``B^(m)``, ``A^(m)`` in ``<layer>_down`` and
``<layer>_up``; per sample the laterals cost ``r (N p + w)`` multiply-adds instead of ``w N p``
(``p``, ``w``: the previous and this layer's widths). Both SB3's (torch) path and the fused numpy
path (:class:`sb3_erp.mt_ppo.fused.kernels.Factored`) compute them factored.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence

import torch as th
from torch import nn


class BPNNModule(nn.Module):
    """The tensors of one task's module: its own layers, its head and the laterals coming into it.

    :param index: this module's position among the modules (its block in the fused tensors).
    :param n_tasks: number of modules in the network.
    :param in_dim: input size (the observation's).
    :param hidden: hidden layer sizes.
    :param out_dim: size of this task's output head.
    :param lateral: whether the module has incoming laterals (with ``n_tasks > 1``).
    :param lateral_output: whether the head has incoming laterals too (only with ``lateral``).
    :param sources: the modules its laterals come from (default: every other module).
    :param rank: low-rank laterals: the laterals into each layer as ``A B`` of this rank
        (default: full lateral maps).
    """

    def __init__(
        self,
        index: int,
        n_tasks: int,
        in_dim: int,
        hidden: Sequence[int],
        out_dim: int,
        lateral: bool,
        lateral_output: bool,
        sources: Sequence[int] | None = None,
        rank: int | None = None,
    ) -> None:
        super().__init__()
        self.index = index
        #: Rank of the lateral maps (``None``: full).
        self.rank = rank
        self.n_tasks = n_tasks
        everyone = [t for t in range(n_tasks) if t != index]
        #: The modules this module's laterals come from.
        self.sources = everyone if sources is None else sorted(int(t) for t in sources)
        if not set(self.sources) <= set(everyone):
            raise ValueError(f"module {index}: lateral sources {self.sources} must be other modules in 0..{n_tasks - 1}")
        #: Whether some modules send no laterals here (their blocks are masked zeros).
        self.subset = len(self.sources) < len(everyone)
        sizes = [in_dim, *hidden]
        outs = [*hidden, out_dim]
        # Layer l (0-based) has laterals for l >= 1; the last "layer" is the head.
        self.fused = [lateral and n_tasks > 1 and i >= 1 and (i < len(hidden) or lateral_output) for i in range(len(outs))]
        self.weights: list[nn.Parameter] = []
        self.biases: list[nn.Parameter] = []
        #: Per layer, ``B`` and ``A`` of low-rank laterals (``None`` elsewhere).
        self.downs: list[nn.Parameter | None] = []
        self.ups: list[nn.Parameter | None] = []
        self._previous = sizes
        # Plain attributes rather than ParameterLists: a flat module tree keeps parameters() cheap
        # (SB3 walks it at every minibatch to clip gradients).
        for layer, (width, fused) in enumerate(zip(outs, self.fused)):
            name = "head" if layer == len(hidden) else f"layer{layer}"
            previous = sizes[layer]
            low_rank = fused and rank is not None
            weight = nn.Parameter(th.zeros(width, n_tasks * previous if fused and not low_rank else previous))
            bias = nn.Parameter(th.zeros(n_tasks, width) if fused else th.zeros(width))
            self.register_parameter(f"{name}_weight", weight)
            self.register_parameter(f"{name}_bias", bias)
            self.weights.append(weight)
            self.biases.append(bias)
            down = up = None
            if low_rank:
                down = nn.Parameter(th.zeros(int(rank), n_tasks * previous))
                up = nn.Parameter(th.zeros(width, int(rank)))
                self.register_parameter(f"{name}_down", down)
                self.register_parameter(f"{name}_up", up)
            self.downs.append(down)
            self.ups.append(up)
        self._mask_laterals = False
        for layer in range(len(outs)):
            for p, own, present in self.lateral_parts(layer):
                p.register_hook(self._masker(own, present))

    def low_rank(self, layer: int) -> bool:
        """Whether ``layer``'s laterals are factored (``lateral_rank``)."""
        return self.downs[layer] is not None

    def lateral_parts(self, layer: int) -> list[tuple[nn.Parameter, th.Tensor, th.Tensor | None]]:
        """The tensors of ``layer`` holding laterals, each with the mask of its own entries (what
        trains while laterals are frozen) and, if some entries are absent laterals, the mask of
        the present ones (``None``: all present)."""
        if not self.fused[layer]:
            return []
        weight, bias = self.weights[layer], self.biases[layer]
        bias_present = self.present_mask(layer, along_columns=False) if self.subset else None
        parts = [(bias, self._own_mask(bias, layer, along_columns=False), bias_present)]
        if self.low_rank(layer):
            down, up = self.downs[layer], self.ups[layer]
            assert down is not None and up is not None
            down_present = self.present_mask(layer, along_columns=True)
            down_present[:, self._block(layer, self.index)] = 0.0  # B reads the sources only
            return [*parts, (down, th.zeros_like(down), down_present), (up, th.zeros_like(up), None)]
        weight_present = self.present_mask(layer, along_columns=True) if self.subset else None
        return [(weight, self._own_mask(weight, layer, along_columns=True), weight_present), *parts]

    # --- blocks ----------------------------------------------------------------------------

    def _block(self, layer: int, source: int) -> slice:
        width = self._previous[layer]
        return slice(source * width, (source + 1) * width)

    def _own_mask(self, tensor: th.Tensor, layer: int, along_columns: bool) -> th.Tensor:
        mask = th.zeros_like(tensor)
        if along_columns:
            mask[:, self._block(layer, self.index)] = 1.0
        else:
            mask[self.index] = 1.0
        return mask

    def present_mask(self, layer: int, along_columns: bool) -> th.Tensor:
        """Ones where ``layer``'s weight (``along_columns``; with low-rank laterals, ``B``) or bias
        holds its own or a source's block, zeros on the blocks of modules that send it no laterals."""
        if along_columns:
            down = self.downs[layer]
            tensor = self.weights[layer] if down is None else down
        else:
            tensor = self.biases[layer]
        mask = th.zeros_like(tensor)
        for source in [self.index, *self.sources]:
            if along_columns:
                mask[:, self._block(layer, source)] = 1.0
            else:
                mask[source] = 1.0
        return mask

    def _masker(self, mask: th.Tensor, present: th.Tensor | None = None) -> Callable[[th.Tensor], th.Tensor]:
        def hook(grad: th.Tensor) -> th.Tensor:
            if self._mask_laterals:
                return grad * mask
            return grad if present is None else grad * present

        return hook

    def own_weight(self, layer: int) -> th.Tensor:
        """``W^(m)`` of ``layer`` (the head is layer ``len(hidden)``), a view."""
        w = self.weights[layer]
        return w[:, self._block(layer, self.index)] if self.fused[layer] and not self.low_rank(layer) else w

    def own_bias(self, layer: int) -> th.Tensor:
        """``b^(m)`` of ``layer``, a view."""
        b = self.biases[layer]
        return b[self.index] if self.fused[layer] else b

    def lateral_weight(self, layer: int, source: int) -> th.Tensor:
        """``U^(m:source)`` of ``layer``, a view; only where the layer has laterals (a masked
        zero block for a module outside :attr:`sources`). With low-rank laterals it is computed,
        ``A B^(m:source)``, not a view."""
        if not self.fused[layer] or source == self.index:
            raise ValueError(f"layer {layer} of module {self.index} has no lateral from module {source}")
        down, up = self.downs[layer], self.ups[layer]
        if down is not None and up is not None:
            return up @ down[:, self._block(layer, source)]
        return self.weights[layer][:, self._block(layer, source)]

    def lateral_bias(self, layer: int, source: int) -> th.Tensor:
        """``b^(m:source)`` of ``layer``, a view; only where the layer has laterals."""
        if not self.fused[layer] or source == self.index:
            raise ValueError(f"layer {layer} of module {self.index} has no lateral from module {source}")
        return self.biases[layer][source]

    def laterals_at_zero_moments(self, optimizer: th.optim.Optimizer) -> bool:
        """Whether the optimizer holds no non-zero moment for any lateral entry of this module."""
        for layer in range(len(self.fused)):
            for p, own, _ in self.lateral_parts(layer):
                lateral = 1.0 - own
                for value in optimizer.state.get(p, {}).values():
                    if th.is_tensor(value) and value.shape == p.shape and bool((value * lateral).any()):
                        return False
        return True


def init_module(module: BPNNModule, heads: int, ortho_init: bool, head_gain: float, lateral_gain: float) -> None:
    """Initialise one module: its own layers orthogonal (hidden gain ``sqrt(2)``, head
    ``head_gain``; else ``nn.Linear``'s), its laterals orthogonal of ``lateral_gain`` (the head's
    on the head's scale, so a small initial actor output stays small), absent ones zero.

    :param module: the module.
    :param heads: the index of its head layer (its number of hidden layers).
    :param ortho_init: orthogonal initialisation.
    :param head_gain: gain of the head.
    :param lateral_gain: gain of the laterals; 0 starts them at zero.
    """
    for layer in range(heads + 1):
        own_gain = head_gain if layer == heads else math.sqrt(2)
        if ortho_init:
            nn.init.orthogonal_(module.own_weight(layer), gain=own_gain)
        else:
            nn.init.kaiming_uniform_(module.own_weight(layer), a=math.sqrt(5))  # nn.Linear's default
        if not module.fused[layer]:
            continue
        gain = (head_gain if layer == heads else lateral_gain) if lateral_gain > 0 else 0.0
        if module.low_rank(layer):
            BPNN._init_low_rank(module, layer, gain)
            continue
        for source in range(module.n_tasks):
            if source != module.index:
                block = module.lateral_weight(layer, source)
                present = source in module.sources
                nn.init.orthogonal_(block, gain=gain) if gain > 0 and present else nn.init.zeros_(block)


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
    :param lateral_sources: each module's laterals from the ``k`` modules before it (cyclically)
        rather than from every other module; ``None``: every other (the paper's BPNN).
    :param lateral_rank: low-rank laterals: the laterals into each layer of a module as one map
        ``A B`` of this rank; ``None``: full maps (the paper's BPNN).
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
        lateral_sources: int | None = None,
        lateral_rank: int | None = None,
    ) -> None:
        super().__init__()
        if lateral_rank is not None and (
            isinstance(lateral_rank, bool) or int(lateral_rank) != lateral_rank or lateral_rank < 1
        ):
            raise ValueError(f"lateral_rank must be a positive integer, got {lateral_rank!r}")
        if lateral_rank is not None and not lateral:
            raise ValueError("lateral_rank factors the laterals: it needs lateral=True")
        if n_tasks < 1:
            raise ValueError(f"n_tasks must be >= 1, got {n_tasks}")
        if lateral_sources is not None and not 1 <= lateral_sources <= max(n_tasks - 1, 1):
            raise ValueError(f"lateral_sources must be in 1..{max(n_tasks - 1, 1)} for {n_tasks} tasks, got {lateral_sources}")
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
        self.lateral_sources = lateral_sources
        self.lateral_rank = None if lateral_rank is None or not self.lateral else int(lateral_rank)
        self.task_modules = nn.ModuleList(
            BPNNModule(
                m,
                n_tasks,
                in_dim,
                hidden,
                out_dim,
                self.lateral,
                self.lateral_output,
                self._sources(m, n_tasks, lateral_sources),
                self.lateral_rank,
            )
            for m, out_dim in enumerate(out_dims)
        )
        self._init_weights(ortho_init, head_gain, lateral_gain)
        self._params = list(self.parameters())
        self._cache: tuple[tuple, list[tuple[th.Tensor, th.Tensor]]] | None = None

    @staticmethod
    def _sources(task: int, n_tasks: int, k: int | None) -> list[int] | None:
        """The ``k`` modules before ``task``, cyclically; ``None`` (every other) without ``k``."""
        if k is None or n_tasks == 1:
            return None
        return [(task - j) % n_tasks for j in range(1, k + 1)]

    def _init_weights(self, ortho_init: bool, head_gain: float, lateral_gain: float) -> None:
        with th.no_grad():
            for module in self.task_modules:
                init_module(module, len(self.hidden), ortho_init, head_gain, lateral_gain)

    @staticmethod
    def _init_low_rank(module: BPNNModule, layer: int, gain: float) -> None:
        """``B`` with orthonormal rows over the sources' blocks, ``A`` orthogonal of ``gain``
        (zeros for 0: ``B`` stays non-zero so that ``A`` still gets gradients): the ``r`` singular
        values of ``A B`` are ``gain``, as those of each source's block of a full lateral map."""
        down, up = module.downs[layer], module.ups[layer]
        assert down is not None and up is not None
        everything = th.arange(down.shape[1])
        columns = th.cat([everything[module._block(layer, s)] for s in module.sources])
        compact = th.empty(down.shape[0], len(columns))
        nn.init.orthogonal_(compact)
        down.zero_()
        down[:, columns] = compact
        nn.init.orthogonal_(up, gain=gain) if gain > 0 else nn.init.zeros_(up)

    def reads(self, task: int) -> list[int]:
        """The modules ``task``'s outputs depend on, ``task`` first, then in task order: every
        module with subset laterals of none, else those its laterals reach through the layers."""
        if not self.lateral:
            return [task]
        module = self.task_modules[task]
        # Going down from the head: the modules whose layer l is read also read their sources'
        # layer l - 1 where layer l has laterals (the set only grows, so it ends as the union).
        needed = {task}
        for layer in range(len(self.hidden), 0, -1):
            if module.fused[layer]:
                needed |= {s for m in needed for s in self.task_modules[m].sources}
        return [task] + [m for m in range(self.n_tasks) if m != task and m in needed]

    def task_parameters(self, task: int) -> Iterator[nn.Parameter]:
        """The tensors that train with ``task``: its module, its head and the laterals into it.

        :param task: task index.
        """
        yield from self.task_modules[task].parameters()

    def freeze_laterals(self, frozen: bool, optimizer: th.optim.Optimizer | None = None) -> None:
        """Mask (``True``) or unmask the lateral blocks' gradients of every module.

        :param frozen: whether laterals are frozen.
        :param optimizer: the optimizer training this network: freezing is refused if it holds
            non-zero moments for a lateral entry, which would keep moving it.
        """
        if frozen and optimizer is not None:
            bad = [m.index for m in self.task_modules if not m.laterals_at_zero_moments(optimizer)]
            if bad:
                raise RuntimeError(
                    f"the laterals of modules {bad} have been trained: their optimizer moments would keep moving them, "
                    "so they cannot be frozen again (the paper freezes them only in the jumpstart, before they ever train)"
                )
        for module in self.task_modules:
            module._mask_laterals = frozen

    def _stacked(self) -> list[tuple[th.Tensor, ...]]:
        """Every module's hidden-layer rows stacked per layer, as ``(weights, biases)``, plus
        ``(downs, ups)`` where the laterals are low-rank.

        Cached when no autograd is needed, keyed on the parameters' version counters (an optimizer
        step, ``load_state_dict`` or any in-place change bumps them, so a stale entry is never used).
        """
        needs_graph = th.is_grad_enabled() and any(p.requires_grad for p in self._params)
        if not needs_graph:
            key = tuple((p._version, p.data_ptr()) for p in self._params)
            if self._cache is not None and self._cache[0] == key:
                return self._cache[1]
        modules = self.task_modules
        stacked: list[tuple[th.Tensor, ...]] = []
        for layer in range(len(self.hidden)):
            weights = th.stack([m.weights[layer] for m in modules])
            biases = th.stack([m.biases[layer] for m in modules])
            # Eq. 1 sums the own bias and one bias per lateral pair.
            entry: tuple[th.Tensor, ...] = (weights, (biases.sum(dim=1) if modules[0].fused[layer] else biases)[:, None])
            if modules[0].low_rank(layer):
                entry += (th.stack([m.downs[layer] for m in modules]), th.stack([m.ups[layer] for m in modules]))
            stacked.append(entry)
        if not needs_graph:
            self._cache = (key, stacked)
        return stacked

    def forward(self, x: th.Tensor, task: int) -> th.Tensor:
        """Output of ``task``'s head for a batch of inputs ``x`` of shape ``(batch, in_dim)``."""
        module = self.task_modules[task]
        if not self.lateral:
            h = x
            for w, b in zip(module.weights[:-1], module.biases[:-1]):
                h = self.activation(nn.functional.linear(h, w, b))
            return nn.functional.linear(h, module.weights[-1], module.biases[-1])
        stacked = self._stacked()
        batch = x.shape[0]
        w, b = stacked[0][:2]
        h = self.activation(th.matmul(x, w.transpose(1, 2)) + b)
        for entry in stacked[1:]:
            # (n_tasks, batch, width) -> (batch, n_tasks * width): every module's input, laterals included.
            h_all = h.transpose(0, 1).reshape(batch, -1)
            if len(entry) == 2:
                w, b = entry
                h = self.activation(th.matmul(h_all, w.transpose(1, 2)) + b)
            else:
                w, b, down, up = entry
                # Own rows on the module's own input, then the laterals through rank r.
                lateral = th.matmul(th.matmul(h_all, down.transpose(1, 2)), up.transpose(1, 2))
                h = self.activation(th.matmul(h, w.transpose(1, 2)) + lateral + b)
        if not self.lateral_output:
            return nn.functional.linear(h[task], module.weights[-1], module.biases[-1])
        last = h.transpose(0, 1).reshape(batch, -1)
        down, up = module.downs[-1], module.ups[-1]
        if down is not None and up is not None:
            own = nn.functional.linear(h[task], module.weights[-1], module.biases[-1].sum(dim=0))
            return own + nn.functional.linear(nn.functional.linear(last, down), up)
        return nn.functional.linear(last, module.weights[-1], module.biases[-1].sum(dim=0))
