"""SB3's ``PPO.train`` for :class:`~sb3_erp.common.policies.bpnn_policy.BPNNPolicy`, fused into a few numpy calls.

A minibatch step of SB3's PPO on the paper's tiny modules is almost all per-operation overhead:
autograd nodes, ``torch.distributions`` objects, ``clip_grad_norm_`` and Adam over a dozen small
tensors, about 2.6 ms for arithmetic worth microseconds. :class:`FusedPPOUpdate` runs the same
update (same minibatches from the same numpy permutations, same loss, gradient clipping and Adam)
with:

* actor and critic as one stacked dense network: hidden layer ``l`` of every module is one
  ``(2, in, out)`` matrix (2 = actor, critic) whose column block ``i`` is module ``i``'s rows of
  Eq. 1 (its own weights and the laterals into it) and whose zero blocks are absent laterals;
  modules are ordered with the trained task first, so what trains is the first column block
  (with low-rank laterals a layer that has laterals is :class:`Factored` instead: each module's
  own block and its rank-``r`` projection of the others, with no ``N p x N w`` matrix);
* a hand-written backward of that network and of PPO's clipped loss, Gaussian log-likelihood,
  entropy and value loss;
* Adam (``torch.optim.Adam``'s update, step for step) on one flat vector holding exactly the
  trainable entries: the trained task's modules, heads and log-std and the laterals into its
  modules, masked in the jumpstart. Nothing else is read back, so frozen parameters and their
  optimizer state cannot move.
* what an update cannot change computed once per update instead of once per minibatch: the
  other modules' first hidden layer reads only the observation through frozen weights, and so
  does their part of the second layer's pre-activation (their rows into their own columns). With
  wide modules that block is most of a minibatch's forward (four 64-unit modules: 192 x 192 of
  the second layer's 256 x 256); :data:`SPLIT_FROZEN_MIN` sets where it pays.

At the end the flat vector and Adam's moments are written back into the policy's tensors and
``policy.optimizer.state``, and SB3's ``train/*`` keys are logged, so the autograd path
(``MultiTaskPPO(fused=False)``) and this one are interchangeable at any iteration. The
results agree to float32 rounding, not bit for bit (sums run in another order);
``tests/test_fused_update.py`` compares them. :func:`~sb3_erp.mt_ppo.fused.support.unsupported_reason` names what
the fused path does not cover (other activations, value clipping, gSDE, ...): then SB3's ``train`` runs.
"""

from __future__ import annotations

import math
import warnings
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.utils import explained_variance

from sb3_erp.common.multitask.vec_env import clip_ufunc
from sb3_erp.mt_ppo.fused import kernels
from sb3_erp.mt_ppo.fused.kernels import LOG_SQRT_2PI, Factored, dense_forward, factored_backward, tanh_slope
from sb3_erp.mt_ppo.fused.layout import Layout

if TYPE_CHECKING:
    # The algorithm these serve (MultiTaskPPO, an SB3 PPO), named by SB3's class: the fused
    # path does not import the algorithm that owns it.
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.policies import BasePolicy

    from sb3_erp.common.policies.bpnn_policy import BPNNPolicy


#: Entries of the second hidden layer's frozen block (the other modules' rows into their own
#: columns) from which :class:`_FlatNet` multiplies it once per update rather than per minibatch.
#: The split sums the layer in two parts, so results move at float32 rounding; the paper's
#: 2-unit modules (a 4 x 4 block), where it would not pay, stay far below it, bit for bit.
SPLIT_FROZEN_MIN = 64 * 64
#: The most bytes the per-update constants of the split may take (else every minibatch runs whole).
SPLIT_MAX_BYTES = 256 * 2**20


@dataclass(frozen=True)
class _Split:
    """Where the trained module's blocks end in the first two stacked hidden layers (it is first)."""

    first: int  #: the trained module's units in the first hidden layer
    second: int  #: and in the second


def _frozen_split(layout: Layout) -> _Split | None:
    """The split of :class:`_FlatNet`'s forward for ``layout``, or ``None`` where it does not apply
    (modules in task order, low-rank laterals, one hidden layer, no laterals, a small block)."""
    weights = layout.weights
    if layout.canonical or len(weights) < 3 or any(isinstance(w, Factored) for w in weights):
        return None
    s0, s1 = layout.segments[0], layout.segments[1]
    if s0.cols.start != 0 or s1.cols.start != 0 or s1.rows != slice(None):
        return None
    frozen_first, frozen_second = weights[0].shape[2] - s0.cols.stop, weights[1].shape[2] - s1.cols.stop
    if frozen_first * frozen_second < max(SPLIT_FROZEN_MIN, 1):
        return None
    return _Split(s0.cols.stop, s1.cols.stop)


class _FlatNet:
    """The stacked dense actor-critic of one update, its flat trainable vector and Adam's moments."""

    def __init__(self, layout: Layout, optimizer: th.optim.Optimizer, laterals_frozen: bool) -> None:
        self.layout = layout
        steps = {float(optimizer.state[p]["step"]) if "step" in optimizer.state[p] else 0.0 for p in layout.trainable}
        if len(steps) != 1:
            raise RuntimeError(f"the trainable parameters have taken different numbers of Adam steps: {sorted(steps)}")
        self.step = steps.pop()
        values = layout.gather(list(layout.params))
        self.weights, self.biases = layout.dense(values)
        self.theta = values[layout.labels]
        self.exp_avg, self.exp_avg_sq = (
            layout.gather([optimizer.state[p].get(key) if p in optimizer.state else None for p in layout.params])[
                layout.labels
            ]
            for key in ("exp_avg", "exp_avg_sq")
        )
        self.mask = layout.mask_jumpstart if laterals_frozen else layout.mask_main
        # The backward multiplies by every layer's transposed weights (the second layer's rows of
        # the trained module only): kept contiguous, updated with the weights at every step.
        # (Factored layers multiply by their arrays' transposed views instead.)
        first = layout.segments[0].cols
        self.transposed = [np.empty(0, dtype=np.float32)] + [
            np.empty(0, dtype=np.float32)
            if isinstance(w, Factored)
            else np.ascontiguousarray((w if layer > 1 else w[:, first, :]).transpose(0, 2, 1))
            for layer, w in enumerate(self.weights)
            if layer > 0
        ]
        #: The modules' inputs of every Factored layer in the last forward (for the backward).
        self.inputs: dict[int, np.ndarray] = {}
        self.split = _frozen_split(layout)
        #: Per rollout row, the other modules' first hidden layer and their part of the second
        #: layer's pre-activation (bias excluded), ``(2, rows, units)`` each (:meth:`freeze_rows`).
        self.constants: tuple[np.ndarray, np.ndarray] | None = None

    def freeze_rows(self, x: np.ndarray) -> bool:
        """Compute the split's constants for the rollout's observations ``x``; whether it applies.

        :param x: the rollout's inputs ``(rows, in_dim)``, in the order :meth:`forward`'s ``rows`` index.
        """
        split = self.split
        if split is None:
            return False
        w0, w1 = self.weights[0], self.weights[1]
        size = 2 * x.shape[0] * (w0.shape[2] - split.first + w1.shape[2] - split.second) * 4
        if size > SPLIT_MAX_BYTES:
            return False
        h1 = kernels.matmul(x, w0[:, :, split.first :])
        np.add(h1, self.biases[0][:, None, split.first :], out=h1)
        np.tanh(h1, out=h1)
        self.constants = (h1, kernels.matmul(h1, w1[:, split.first :, split.second :]))
        return True

    @property
    def log_std(self) -> np.ndarray:
        return self.theta[self.layout.log_std]

    def forward(self, x: np.ndarray, rows: np.ndarray | None = None) -> tuple[list[np.ndarray], np.ndarray]:
        """Every layer's activations (input first) and the heads' output, actor and critic on axis 0.

        :param x: the minibatch's inputs ``(batch, in_dim)``.
        :param rows: their rows among :meth:`freeze_rows`' (the split's constants), if it applies.
        """
        hs = [x]
        self.inputs = {}
        if rows is None or self.constants is None or self.split is None:
            return hs, dense_forward(self.weights, self.biases, x, hs, self.inputs)
        split, (h1_frozen, pre_frozen) = self.split, self.constants
        w0, w1 = self.weights[0], self.weights[1]
        a, b = split.first, split.second
        h1 = np.empty((2, x.shape[0], w0.shape[2]), dtype=np.float32)
        trained = h1[:, :, :a]
        trained[...] = kernels.matmul(x, w0[:, :, :a])
        np.add(trained, self.biases[0][:, None, :a], out=trained)
        np.tanh(trained, out=trained)
        np.take(h1_frozen, rows, axis=1, out=h1[:, :, a:])
        h2 = np.empty((2, x.shape[0], w1.shape[2]), dtype=np.float32)
        h2[:, :, :b] = kernels.matmul(h1, w1[:, :, :b])
        np.add(kernels.matmul(trained, w1[:, :a, b:]), np.take(pre_frozen, rows, axis=1), out=h2[:, :, b:])
        np.add(h2, self.biases[1][:, None, :], out=h2)
        np.tanh(h2, out=h2)
        hs += [h1, h2]
        return hs, dense_forward(self.weights[2:], self.biases[2:], h2, hs)

    def gradient(self, hs: list[np.ndarray], d_out: np.ndarray, d_log_std: np.ndarray) -> np.ndarray:
        """The flat vector's gradient, given the loss's gradient at the heads and at the log-std."""
        segments = self.layout.segments
        n_layers = len(self.weights)
        grads: list[np.ndarray] = [d_log_std] * (2 * n_layers + 1)
        grad = d_out
        # The first layer has no laterals: below it only the trained module's block of the
        # gradient is read, so the second layer's backward computes that block alone.
        first = segments[0].cols
        for layer in range(n_layers - 1, -1, -1):
            seg = segments[layer]
            if layer == 0:
                g_cols = grad * tanh_slope(hs[1][:, :, first])
                grads[0] = kernels.matmul(hs[0].T, g_cols)
            else:
                if layer < n_layers - 1:
                    grad *= tanh_slope(hs[layer + 1])
                g_cols = grad[:, :, seg.cols]
                weights = self.weights[layer]
                if isinstance(weights, Factored):
                    assert seg.module is not None
                    d_mix, d_down, grad = factored_backward(grad, hs[layer], self.inputs[layer], weights, seg.module)
                    grads[2 * layer] = d_mix
                    bias = np.add.reduce(g_cols, axis=1)[:, :, None].repeat(seg.bias_shape[2], axis=2)
                    grads[2 * layer + 1] = np.concatenate([bias.reshape(-1), d_down.reshape(-1)])
                    if layer == 1:
                        grad = grad[:, :, first]
                    continue
                grads[2 * layer] = kernels.matmul(hs[layer][:, :, seg.rows].transpose(0, 2, 1), g_cols)
                grad = kernels.matmul(grad, self.transposed[layer])
            # Every bias row of a unit (own and per-lateral) gets the unit's gradient.
            grads[2 * layer + 1] = np.add.reduce(g_cols, axis=1)[:, :, None].repeat(seg.bias_shape[2], axis=2)
        return np.concatenate([part.reshape(-1) for part in grads]) * self.mask

    def adam_step(self, g: np.ndarray, lr: float, betas: tuple[float, float], eps: float, max_norm: float) -> None:
        """``clip_grad_norm_`` then ``Adam.step`` as torch computes them, then the dense weights."""
        beta1, beta2 = betas
        total_norm = math.sqrt(float(np.dot(g, g)))
        g *= min(max_norm / (total_norm + 1e-6), 1.0)
        self.step += 1.0
        self.exp_avg += (1.0 - beta1) * (g - self.exp_avg)
        self.exp_avg_sq *= beta2
        self.exp_avg_sq += (1.0 - beta2) * g * g
        step_size = lr / (1.0 - beta1**self.step)
        denom = np.sqrt(self.exp_avg_sq) / math.sqrt(1.0 - beta2**self.step) + eps
        self.theta -= step_size * self.exp_avg / denom
        theta = self.theta
        first = self.layout.segments[0].cols
        for seg in self.layout.segments:
            weights = self.weights[seg.layer]
            if isinstance(weights, Factored):
                weights.mix[:, seg.module] = theta[seg.weight].reshape(seg.weight_shape)
                weights.down[:, :, seg.down_cols] = theta[seg.down].reshape(seg.down_shape)
                self.biases[seg.layer][:, seg.cols] = np.add.reduce(theta[seg.bias].reshape(seg.bias_shape), axis=2)
                continue
            weights[:, seg.rows, seg.cols] = theta[seg.weight].reshape(seg.weight_shape)
            self.biases[seg.layer][:, seg.cols] = np.add.reduce(theta[seg.bias].reshape(seg.bias_shape), axis=2)
            if seg.layer > 1:
                self.transposed[seg.layer][:, seg.cols, seg.rows] = weights[:, seg.rows, seg.cols].transpose(0, 2, 1)
            elif seg.layer == 1:
                self.transposed[1][:, seg.cols, :] = weights[:, first, seg.cols].transpose(0, 2, 1)

    def write_back(self, optimizer: th.optim.Optimizer) -> None:
        """The flat vector into the policy's tensors, the moments and step into the optimizer's state."""
        layout = self.layout
        layout.scatter(self.theta, layout.trainable)
        for p in layout.trainable:
            state = optimizer.state[p]
            if "step" not in state:
                state["step"] = th.tensor(0.0)
                state["exp_avg"] = th.zeros_like(p, memory_format=th.preserve_format)
                state["exp_avg_sq"] = th.zeros_like(p, memory_format=th.preserve_format)
            state["step"].fill_(self.step)
        layout.scatter(self.exp_avg, [optimizer.state[p]["exp_avg"] for p in layout.trainable])
        layout.scatter(self.exp_avg_sq, [optimizer.state[p]["exp_avg_sq"] for p in layout.trainable])


@dataclass(frozen=True)
class PPOSettings:
    """What an update reads of the algorithm, passed to it explicitly (``PPO``'s names).

    :param n_epochs: epochs over the rollout.
    :param batch_size: minibatch size.
    :param normalize_advantage: advantages normalised per minibatch.
    :param target_kl: the early stop's KL limit, or ``None``.
    :param ent_coef: entropy coefficient.
    :param vf_coef: value-loss coefficient.
    :param max_grad_norm: gradient-norm clip.
    :param clip_range: PPO's clip range for this update (the schedule already evaluated).
    :param verbose: 1 prints the early stop, as ``PPO.train``.
    """

    n_epochs: int
    batch_size: int
    normalize_advantage: bool
    target_kl: float | None
    ent_coef: float
    vf_coef: float
    max_grad_norm: float
    clip_range: float
    verbose: int = 0

    @classmethod
    def of(cls, algorithm: PPO, clip_range: float) -> PPOSettings:
        """The settings of ``algorithm`` (its public attributes) with this update's ``clip_range``.

        :param algorithm: the PPO whose update this is.
        :param clip_range: the clip range for the update.
        """
        return cls(
            n_epochs=algorithm.n_epochs,
            batch_size=algorithm.batch_size,
            normalize_advantage=algorithm.normalize_advantage,
            target_kl=algorithm.target_kl,
            ent_coef=float(algorithm.ent_coef),
            vf_coef=float(algorithm.vf_coef),
            max_grad_norm=float(algorithm.max_grad_norm),
            clip_range=float(clip_range),
            verbose=algorithm.verbose,
        )


def rollout_data(buffer: RolloutBuffer) -> np.ndarray:
    """The rollout buffer as one float32 array: observations, actions, log-probs, advantages, returns.

    :param buffer: a full rollout buffer (flattened in place, as ``RolloutBuffer.get`` does).
    """
    if not buffer.generator_ready:  # flattened in place, as RolloutBuffer.get does
        for name in ("observations", "actions", "values", "log_probs", "advantages", "returns"):
            buffer.__dict__[name] = buffer.swap_and_flatten(buffer.__dict__[name])
        buffer.generator_ready = True
    n = buffer.buffer_size * buffer.n_envs
    parts = [buffer.observations, buffer.actions, buffer.log_probs, buffer.advantages, buffer.returns]
    return np.concatenate([part.reshape(n, -1) for part in parts], axis=1, dtype=np.float32)


def _normalized_per_minibatch(advantages: np.ndarray, batch_size: int) -> np.ndarray:
    """Each consecutive minibatch's advantages minus their mean, over their std (ddof 1) + 1e-8.

    As ``PPO.train`` (``normalize_advantage``), for all minibatches of an epoch at once; a last
    minibatch of one sample stays as it is.
    """
    out = advantages.copy()
    if batch_size < 2:
        return out
    full = len(advantages) // batch_size * batch_size
    if full:
        block = advantages[:full].reshape(-1, batch_size)
        mean, std = block.mean(axis=1, keepdims=True), block.std(axis=1, ddof=1, keepdims=True)
        out[:full] = ((block - mean) / (std + 1e-8)).reshape(-1)
    tail = advantages[full:]
    if len(tail) > 1:
        out[full:] = (tail - tail.mean()) / (tail.std(ddof=1) + 1e-8)
    return out


#: One minibatch's PPO terms for :func:`ppo_epochs`: its log-ratios, value errors, entropy loss,
#: and what takes the step given the loss's gradient at the log-probabilities.
MinibatchTerms = tuple[np.ndarray, np.ndarray, float, Callable[[np.ndarray], None]]
#: What :func:`ppo_epochs` records per minibatch: clipped surrogate, ratio, value error,
#: log-ratio, entropy loss (for :meth:`FusedPPOUpdate._log`).
Records = list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]]


def ppo_epochs(
    settings: PPOSettings,
    data: np.ndarray,
    advantage_column: int,
    minibatch: Callable[[np.ndarray, np.ndarray], MinibatchTerms],
) -> tuple[Records, int, list[float], int]:
    """``PPO.train``'s epochs and minibatches over the rollout rows ``data``: one permutation per
    epoch (as ``RolloutBuffer.get``), advantages normalised per minibatch, the clipped surrogate,
    ``target_kl``'s early stop; the network's part is ``minibatch``.

    :param settings: the update's settings.
    :param data: one row per sample, the advantages in ``advantage_column``.
    :param advantage_column: the column of ``data`` holding the advantages.
    :param minibatch: given a minibatch's rows and normalised advantages, its terms (the forward).
    :return: the records of every minibatch, where the last epoch's start, its KL estimates, and
        the updates made (what ``PPO.train`` adds to ``_n_updates``).
    """
    n = data.shape[0]
    records: Records = []
    approx_kl_divs: list[float] = []
    last_epoch = 0
    clip_range, batch_size, target_kl = settings.clip_range, settings.batch_size, settings.target_kl
    for epoch in range(settings.n_epochs):
        approx_kl_divs, last_epoch = [], len(records)
        epoch_rows = data[np.random.permutation(n)]
        epoch_advantages = epoch_rows[:, advantage_column]
        if settings.normalize_advantage:
            epoch_advantages = _normalized_per_minibatch(epoch_advantages, batch_size)
        for start in range(0, n, batch_size):
            rows = epoch_rows[start : start + batch_size]
            advantages = epoch_advantages[start : start + batch_size]
            size = rows.shape[0]
            log_ratio, error, entropy_loss, step = minibatch(rows, advantages)
            ratio = np.exp(log_ratio)
            pg1 = advantages * ratio
            pg2 = advantages * clip_ufunc(ratio, 1 - clip_range, 1 + clip_range)
            records.append((np.minimum(pg1, pg2), ratio, error, log_ratio, entropy_loss))
            if target_kl is not None:
                approx_kl_divs.append(float(np.mean((ratio - 1) - log_ratio)))
                if approx_kl_divs[-1] > 1.5 * target_kl:
                    if settings.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_divs[-1]:.2f}")
                    return records, last_epoch, approx_kl_divs, epoch + 1
            # min() passes the gradient of the unclipped term where it is the smaller one (ties included).
            step((-1.0 / size) * advantages * (pg1 <= pg2) * ratio)
    return records, last_epoch, approx_kl_divs, settings.n_epochs


def _same_tensors(a: list[th.Tensor], b: list[th.Tensor]) -> bool:
    return len(a) == len(b) and all(x is y for x, y in zip(a, b))


class FusedPPOUpdate:
    """Runs ``model.train()``'s PPO update on the active task with the fused network and Adam.

    Layouts are built once per task and reused (the module structure never changes).
    """

    #: Index maps kept at most (bytes): past it the least recently used layouts are rebuilt when
    #: needed. Task-first layouts of many wide modules hold one stacked network each (50 tasks x 64
    #: units: 82 MB a task); canonical ones share their hidden layers and stay far below it.
    max_layout_bytes = 512 * 2**20

    def __init__(self) -> None:
        self._layouts: OrderedDict[tuple[int, bool], Layout] = OrderedDict()
        #: Layouts evicted for the byte budget (a rebuild of one of them means the layouts thrash).
        self._evicted: set[tuple[int, bool]] = set()
        self._warned = False

    def layout(self, policy: BPNNPolicy, task: int, canonical: bool = False) -> Layout:
        """The index maps of ``task`` in ``policy`` (rebuilt if its parameters are other tensors).

        :param policy: the policy.
        :param task: the task.
        :param canonical: modules in task order (see :class:`Layout`) rather than ``task``'s first.
        """
        key = (task, canonical)
        layout = self._layouts.get(key)
        params = list(policy.parameters())
        if layout is None or not _same_tensors(params, layout.params):
            shared = None
            if canonical:
                for (_, other_canonical), other in self._layouts.items():
                    if other_canonical and _same_tensors(other.params, params):
                        shared = list(zip(other.weights[:-1], other.biases[:-1]))
                        break
            if key in self._evicted and not canonical and not self._warned:
                self._warned = True
                warnings.warn(
                    f"the fused path's task-first layouts of {policy.n_tasks} tasks exceed their byte budget "
                    f"(FusedPPOUpdate.max_layout_bytes, {self.max_layout_bytes // 2**20} MB) and are rebuilt as "
                    "the tasks take turns; batched_evaluation=True shares one set of hidden layers between all "
                    "tasks, and with this many tasks low-rank or subset laterals (policy_kwargs lateral_rank=8, or "
                    "lateral_sources=1 past ~30 tasks) cut the layouts and the arithmetic several-fold "
                    "(docs/PERFORMANCE.md, docs/RESULTS.md 'Which method when')",
                    RuntimeWarning,
                    stacklevel=2,
                )
            layout = self._layouts[key] = Layout(policy, task, canonical, shared)  # inserted last
            # Only a new layout can take the maps over the budget: evict here, not at every call.
            while len(self._layouts) > 1 and self._layout_bytes() > self.max_layout_bytes:
                self._evicted.add(self._layouts.popitem(last=False)[0])
        else:
            self._layouts.move_to_end(key)
        return layout

    def _layout_bytes(self) -> int:
        seen: set[int] = set()
        total = 0
        for layout in self._layouts.values():
            arrays = [a for w in layout.weights for a in (w[:2] if isinstance(w, Factored) else (w,))]
            for array in (*arrays, *layout.biases):
                if id(array) not in seen:
                    seen.add(id(array))
                    total += array.nbytes
        return total

    def train(
        self, policy: BPNNPolicy, buffer: RolloutBuffer, settings: PPOSettings, logger: Logger, canonical: bool = False
    ) -> int:
        """One PPO update of ``policy``'s active task on ``buffer``, as ``PPO.train`` does it.

        :param policy: the policy (it passes
            :func:`~sb3_erp.mt_ppo.fused.support.unsupported_reason`), its learning rate already set.
        :param buffer: the task's full rollout buffer.
        :param settings: the update's settings.
        :param logger: where the ``train/`` entries are recorded, as ``PPO.train`` records them.
        :param canonical: the layouts shared by every task (``batched_evaluation``).
        :return: the updates made (what ``PPO.train`` adds to ``_n_updates``).
        """
        policy.set_training_mode(True)
        layout = self.layout(policy, policy.active_task, canonical)
        optimizer = policy.optimizer
        group = optimizer.param_groups[0]
        lr, betas, eps = float(group["lr"]), tuple(group["betas"]), float(group["eps"])
        net = _FlatNet(layout, optimizer, policy.laterals_frozen)
        data = rollout_data(buffer)
        d, a, ac = layout.in_dim, layout.action_dim, layout.action_columns
        width = data.shape[1]
        if net.freeze_rows(data[:, :d]):
            # Each row's index travels with it through the epochs' permutations (exact in float32
            # below 2**24 rows), to find its constants.
            data = np.concatenate([data, np.arange(len(data), dtype=np.float32)[:, None]], axis=1)
        ent_coef, vf_coef, max_norm = settings.ent_coef, settings.vf_coef, settings.max_grad_norm
        entropy_const = a * (0.5 + LOG_SQRT_2PI)
        d_out = [np.zeros((2, 0, 0), dtype=np.float32)]  # reused while the minibatch size stays

        def minibatch(rows: np.ndarray, advantages: np.ndarray) -> MinibatchTerms:
            x, actions = rows[:, :d], rows[:, d : d + ac]
            old_log_prob, returns = rows[:, d + ac], rows[:, d + ac + 2]
            size = rows.shape[0]
            hs, out = net.forward(x, rows[:, width].astype(np.intp) if rows.shape[1] > width else None)
            if layout.discrete:
                # Categorical(logits): log p = logits - logsumexp(logits), as torch computes it.
                shifted = out[0] - out[0].max(axis=1, keepdims=True)
                log_p = shifted - np.log(np.add.reduce(np.exp(shifted), axis=1, keepdims=True))
                p = np.exp(log_p)
                chosen = actions[:, 0].astype(np.int64)
                log_ratio = log_p[np.arange(size), chosen] - old_log_prob
                entropy = -np.add.reduce(p * log_p, axis=1)
                entropy_loss = -float(np.mean(entropy))
            else:
                log_std = net.log_std
                inv_var = np.exp(-2.0 * log_std)
                diff = actions - out[0]
                z2 = diff * diff * inv_var
                log_std_sum = np.add.reduce(log_std)
                log_ratio = -0.5 * np.add.reduce(z2, axis=1) - (log_std_sum + a * LOG_SQRT_2PI) - old_log_prob
                entropy_loss = -(entropy_const + float(log_std_sum))
            error = out[1, :, 0] - returns

            def step(d_log_prob: np.ndarray) -> None:
                # loss = pg loss + ent_coef * entropy loss + vf_coef * value loss.
                if d_out[0].shape[1:] != out.shape[1:]:
                    d_out[0] = np.zeros(out.shape, dtype=np.float32)
                grad = d_out[0]
                if layout.discrete:
                    # d log p_a / d logits = onehot(a) - p; the entropy term -ent_coef * mean(H)
                    # has d/d logits_j = ent_coef / size * p_j (log p_j + H).
                    d_logits = -d_log_prob[:, None] * p
                    d_logits[np.arange(size), chosen] += d_log_prob
                    grad[0] = d_logits + (ent_coef / size) * p * (log_p + entropy[:, None])
                    d_log_std = np.zeros(0, dtype=np.float32)
                else:
                    grad[0] = d_log_prob[:, None] * diff * inv_var
                    d_log_std = np.add.reduce(d_log_prob[:, None] * (z2 - 1.0), axis=0) - ent_coef
                grad[1, :, 0] = (2.0 * vf_coef / size) * error
                net.adam_step(net.gradient(hs, grad, d_log_std), lr, betas, eps, max_norm)

            return log_ratio, error, entropy_loss, step

        records, last_epoch, approx_kl_divs, n_updates = ppo_epochs(settings, data, d + ac + 1, minibatch)
        net.write_back(optimizer)
        log_update(logger, policy, buffer, settings, records, last_epoch, approx_kl_divs)
        return n_updates


def log_update(
    logger: Logger,
    policy: BasePolicy,
    buffer: RolloutBuffer,
    settings: PPOSettings,
    records: Records,
    last_epoch: int,
    approx_kl_divs: list[float],
) -> None:
    """The ``train/`` entries ``PPO.train`` records (``n_updates`` is the algorithm's), from
    :func:`ppo_epochs`' records.

    :param logger: the algorithm's logger.
    :param policy: the policy updated (its ``log_std``, for Gaussian heads).
    :param buffer: the rollout buffer updated on (explained variance).
    :param settings: the update's settings.
    :param records: :func:`ppo_epochs`' records.
    :param last_epoch: where the last epoch's records start.
    :param approx_kl_divs: the last epoch's KL estimates (under ``target_kl``).
    """
    clip_range, vf_coef, ent_coef = settings.clip_range, settings.vf_coef, settings.ent_coef
    sizes = np.array([len(r[1]) for r in records])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])

    def per_minibatch(values: np.ndarray) -> np.ndarray:
        """Means over each minibatch's samples of ``values`` (all minibatches concatenated)."""
        return np.add.reduceat(values, starts) / sizes

    ratio = np.concatenate([r[1] for r in records])
    error = np.concatenate([r[2] for r in records])
    pg_losses = -per_minibatch(np.concatenate([r[0] for r in records]))
    clip_fractions = per_minibatch((np.abs(ratio - 1) > clip_range).astype(np.float32))
    value_losses = per_minibatch(error * error)
    if settings.target_kl is None:
        # SB3 logs the mean over the last epoch's minibatches.
        log_ratio = np.concatenate([r[3] for r in records])
        approx_kl_divs = list(per_minibatch((ratio - 1) - log_ratio)[last_epoch:])
    entropy_losses = [r[4] for r in records]
    loss = pg_losses[-1] + ent_coef * entropy_losses[-1] + vf_coef * value_losses[-1]
    explained_var = explained_variance(buffer.values.flatten(), buffer.returns.flatten())
    logger.record("train/entropy_loss", np.mean(entropy_losses))
    logger.record("train/policy_gradient_loss", np.mean(pg_losses))
    logger.record("train/value_loss", np.mean(value_losses))
    logger.record("train/approx_kl", np.mean(approx_kl_divs))
    logger.record("train/clip_fraction", np.mean(clip_fractions))
    logger.record("train/loss", loss)
    logger.record("train/explained_variance", explained_var)
    if hasattr(policy, "log_std"):  # Gaussian heads, as SB3 logs it
        logger.record("train/std", th.exp(policy.log_std).mean().item())
    logger.record("train/clip_range", clip_range)
