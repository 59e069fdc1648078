"""MTPPO's PPO update (one shared actor-critic MLP, per-sample heads) in numpy.

:class:`~sb3_erp.common.policies.shared_policy.SharedMlpPolicy` trains on every task's rollout each iteration,
so its update is most of an MTPPO iteration, and on SB3's path it is autograd's and Adam's
per-tensor overhead on small minibatches. :class:`FusedSharedUpdate` runs the same update as
``PPO.train`` on the joint buffer: the same permutations, minibatches, per-minibatch advantage
normalisation, clipped surrogate, value and entropy losses, ``clip_grad_norm_`` and Adam, with
actor and critic stacked on one leading axis, each sample's log-probability from its task's head
(routed by the one-hot task id, as ``SharedMlpPolicy.evaluate_actions`` routes it) and the
backward written out by hand. Results agree with SB3's path to float32 rounding
(``tests/test_fused_shared.py``).

A head with no sample in a minibatch gets no gradient on SB3's path (``zero_grad`` leaves it
``None``), so torch's Adam neither moves it nor decays its moments nor counts the step. The
fused update keeps one Adam step count per group (the shared layers and value head; each action
head with its log-std) and skips absent heads in the same way.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from sb3_erp.mt_ppo.fused import kernels
from sb3_erp.mt_ppo.fused.kernels import hidden_forward, tanh_slope
from sb3_erp.mt_ppo.fused.support import training_unsupported_reason
from sb3_erp.mt_ppo.fused.update import (
    MinibatchTerms,
    PPOSettings,
    log_update,
    ppo_epochs,
    rollout_data,
)

if TYPE_CHECKING:
    # The algorithm these serve (MultiTaskPPO, an SB3 PPO), named by SB3's class: the fused
    # path does not import the algorithm that owns it.
    from stable_baselines3 import PPO
    from stable_baselines3.common.buffers import RolloutBuffer
    from stable_baselines3.common.logger import Logger

    from sb3_erp.common.policies.shared_policy import SharedMlpPolicy

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # as torch's Normal computes it

__all__ = ["FusedSharedUpdate", "stacked_head", "stacked_hidden", "unsupported_reason"]


def unsupported_reason(model: PPO) -> str | None:
    """Why :class:`FusedSharedUpdate` cannot run ``model``'s update exactly, or ``None`` if it can.

    :param model: the algorithm, with a ``SharedMlpPolicy``.
    """
    from sb3_erp.common.policies.shared_policy import SharedMlpPolicy

    policy = model.policy
    if type(policy) is not SharedMlpPolicy:
        return f"policy {type(policy).__name__} is not SharedMlpPolicy itself"
    if policy.critic_layer_norm or policy.popart is not None:
        return "a LayerNorm critic or PopArt (the fused path has plain MLPs)"
    if policy.log_std_per_task:
        return "per-task log-stds (the fused update keeps one per head)"
    others = [str(s) for s in policy.head_spaces if not isinstance(s, (spaces.Box, spaces.Discrete))]
    if others:
        return f"heads for {others} (the fused update has Gaussian and categorical heads)"
    if policy.activation_fn is not nn.Tanh:
        return f"activation {policy.activation_fn.__name__} (the fused update has tanh only)"
    if not isinstance(policy.features_extractor, FlattenExtractor) or not policy.share_features_extractor:
        return "a features extractor other than a shared FlattenExtractor"
    extractor = policy.mlp_extractor
    pi, vf = list(extractor.policy_net), list(extractor.value_net)
    if [type(m) for m in pi] != [type(m) for m in vf] or any(
        a.weight.shape != b.weight.shape for a, b in zip(pi[::2], vf[::2]) if isinstance(a, nn.Linear)
    ):
        return "actor and critic of different sizes"
    if not pi:
        return "no hidden layers"
    return training_unsupported_reason(model)


def stacked_hidden(policy: SharedMlpPolicy) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The hidden layers as the fused forward takes them: actor and critic stacked on axis 0,
    weights ``(2, in, out)``, biases ``(2, out)`` (copies of the policy's tensors)."""
    extractor = policy.mlp_extractor
    pi = [m for m in extractor.policy_net if isinstance(m, nn.Linear)]
    vf = [m for m in extractor.value_net if isinstance(m, nn.Linear)]
    with th.no_grad():
        weights = [np.stack([a.weight.numpy().T, c.weight.numpy().T]) for a, c in zip(pi, vf)]
        biases = [np.stack([a.bias.numpy(), c.bias.numpy()]) for a, c in zip(pi, vf)]
    return weights, biases


def stacked_head(policy: SharedMlpPolicy, task: int) -> tuple[np.ndarray, np.ndarray]:
    """``task``'s output layer for the fused forward: its head's weights ``[0]`` and the value
    head ``[1]`` (in its first column, zeros beside it), ``(2, width, head size)`` and ``(2, head size)``."""
    net = policy.action_nets[policy.head_of_task[task]]
    with th.no_grad():
        head_w, head_b = net.weight.numpy().T, net.bias.numpy()
        weight = np.zeros((2, *head_w.shape), dtype=np.float32)
        bias = np.zeros((2, head_b.shape[0]), dtype=np.float32)
        weight[0], bias[0] = head_w, head_b
        weight[1, :, 0] = policy.value_net.weight.numpy()[0]
        bias[1, 0] = policy.value_net.bias.numpy()[0]
    return weight, bias


class _SharedNet:
    """The stacked actor-critic, its heads, one flat trainable vector and Adam's state.

    The flat vector holds, in order: the hidden layers (actor and critic stacked, weights as
    ``(2, in, out)``), the value head, then each action head's weights, bias and log-std. Group 0
    is everything before the action heads; group ``1 + h`` is head ``h``.
    """

    def __init__(self, policy: SharedMlpPolicy) -> None:
        extractor = policy.mlp_extractor
        pi = [m for m in extractor.policy_net if isinstance(m, nn.Linear)]
        vf = [m for m in extractor.value_net if isinstance(m, nn.Linear)]
        # One entry per array of the flat vector: its tensors (one, or the actor's and critic's
        # stacked on a new axis 0) and whether they are stored transposed.
        entries: list[tuple[list[th.Tensor], bool]] = []
        for a, c in zip(pi, vf):
            entries += [([a.weight, c.weight], True), ([a.bias, c.bias], False)]
        entries += [([policy.value_net.weight], True), ([policy.value_net.bias], False)]
        self.group_starts = [0]
        self.n_hidden = len(pi)
        n_fixed = len(entries)
        for net, log_std in zip(policy.action_nets, policy.log_stds):
            self.group_starts.append(sum(self._size(e) for e in entries))
            entries += [([net.weight], True), ([net.bias], False), ([log_std], False)]
        self.entries = entries
        self.shapes = [self._shape(e) for e in entries]
        sizes = [int(np.prod(s)) for s in self.shapes]
        self.offsets = np.cumsum([0, *sizes]).tolist()
        self.group_stops = [*self.group_starts[1:], self.offsets[-1]]
        self.group_of_entry = [0] * n_fixed + [1 + (i - n_fixed) // 3 for i in range(n_fixed, len(entries))]
        self.theta = self._gather(list(self._tensors()))
        self.views = self._views(self.theta)
        self.discrete = [isinstance(s, spaces.Discrete) for s in policy.head_spaces]
        self.head_dims = [int(net.weight.shape[0]) for net in policy.action_nets]
        views, n_hidden = self.views, self.n_hidden
        self.weights = [views[2 * layer] for layer in range(n_hidden)]
        self.biases = [views[2 * layer + 1] for layer in range(n_hidden)]
        self.value_w, self.value_b = views[2 * n_hidden], views[2 * n_hidden + 1]
        self.heads = [(views[i], views[i + 1], views[i + 2]) for i in range(2 * n_hidden + 2, len(views), 3)]
        # The backward multiplies by the transposed weights: kept contiguous, updated with them.
        self.transposed = [np.ascontiguousarray(w.transpose(0, 2, 1)) for w in self.weights]
        self.heads_t = [np.ascontiguousarray(w.T) for w, _, _ in self.heads]
        self.grad = np.zeros_like(self.theta)
        self.grad_views = self._views(self.grad)
        self.tensors = self._tensors()
        self.group_of_tensor = [self.group_of_entry[i] for i, (tensors, _) in enumerate(entries) for _ in tensors]
        self.exp_avg = np.zeros_like(self.theta)
        self.exp_avg_sq = np.zeros_like(self.theta)
        self.steps = [0.0] * len(self.group_starts)

    @staticmethod
    def _size(entry: tuple[list[th.Tensor], bool]) -> int:
        return sum(p.numel() for p in entry[0])

    @staticmethod
    def _shape(entry: tuple[list[th.Tensor], bool]) -> tuple[int, ...]:
        tensors, transposed = entry
        shape = tuple(tensors[0].shape[::-1]) if transposed else tuple(tensors[0].shape)
        return (len(tensors), *shape) if len(tensors) > 1 else shape

    def _tensors(self) -> list[th.Tensor]:
        return [p for tensors, _ in self.entries for p in tensors]

    def _gather(self, values: list[th.Tensor | None]) -> np.ndarray:
        """The flat vector of one tensor per parameter (``None``: zeros), in :attr:`entries`' layout."""
        flat = np.zeros(self.offsets[-1], dtype=np.float32)
        k = 0
        for i, (tensors, transposed) in enumerate(self.entries):
            view = flat[self.offsets[i] : self.offsets[i + 1]].reshape(self.shapes[i])
            for j in range(len(tensors)):
                value = values[k]
                k += 1
                if value is None:
                    continue
                array = value.detach().numpy()
                target = view[j] if len(tensors) > 1 else view
                target[...] = array.T if transposed else array
        return flat

    def _views(self, flat: np.ndarray) -> list[np.ndarray]:
        return [flat[self.offsets[i] : self.offsets[i + 1]].reshape(s) for i, s in enumerate(self.shapes)]

    def load_adam(self, optimizer: th.optim.Optimizer) -> None:
        """Adam's moments and each group's step count from the optimizer's state."""
        states = [optimizer.state.get(p, {}) for p in self.tensors]
        self.exp_avg = self._gather([s.get("exp_avg") for s in states])
        self.exp_avg_sq = self._gather([s.get("exp_avg_sq") for s in states])
        for p, state, group in zip(self.tensors, states, self.group_of_tensor):
            if p.numel() and "step" in state:
                self.steps[group] = float(state["step"])

    def adam_step(self, active: list[int], lr: float, beta1: float, beta2: float, eps: float, max_norm: float) -> None:
        """``clip_grad_norm_`` over the parameters with a gradient, then ``Adam.step`` on the
        ``active`` groups, as torch computes them (inactive heads' gradient entries are zero, so
        the norm is the same), then the transposed copies."""
        g = self.grad
        total_norm = math.sqrt(float(np.dot(g, g)))
        g *= min(max_norm / (total_norm + 1e-6), 1.0)
        for group in active:
            self.steps[group] += 1.0
        # Runs of consecutive active groups with one step count take one slice each.
        runs: list[tuple[int, int, float]] = []
        for group in active:
            start, stop, step = self.group_starts[group], self.group_stops[group], self.steps[group]
            if runs and runs[-1][1] == start and runs[-1][2] == step:
                runs[-1] = (runs[-1][0], stop, step)
            else:
                runs.append((start, stop, step))
        for start, stop, step in runs:
            part = slice(start, stop)
            m, v, grad = self.exp_avg[part], self.exp_avg_sq[part], g[part]
            m += (1.0 - beta1) * (grad - m)
            v *= beta2
            v += (1.0 - beta2) * grad * grad
            step_size = lr / (1.0 - beta1**step)
            denom = np.sqrt(v) / math.sqrt(1.0 - beta2**step) + eps
            self.theta[part] -= step_size * m / denom
        for layer in range(1, self.n_hidden):
            self.transposed[layer][...] = self.weights[layer].transpose(0, 2, 1)
        for group in active[1:]:
            self.heads_t[group - 1][...] = self.heads[group - 1][0].T

    def write_back(self, optimizer: th.optim.Optimizer) -> None:
        """The parameters into the policy's tensors, the moments and steps into the optimizer's state."""
        self.scatter(self.theta, self.tensors)
        for p, group in zip(self.tensors, self.group_of_tensor):
            if not p.numel() or self.steps[group] == 0:
                continue  # never stepped: torch keeps no state for it either
            state = optimizer.state[p]
            if "step" not in state:
                state["step"] = th.tensor(0.0)
                state["exp_avg"] = th.zeros_like(p, memory_format=th.preserve_format)
                state["exp_avg_sq"] = th.zeros_like(p, memory_format=th.preserve_format)
            state["step"].fill_(self.steps[group])
        for key, flat in (("exp_avg", self.exp_avg), ("exp_avg_sq", self.exp_avg_sq)):
            into = [optimizer.state[p][key] if p in optimizer.state else th.empty_like(p) for p in self.tensors]
            self.scatter(flat, into)

    def scatter(self, flat: np.ndarray, into: list[th.Tensor]) -> None:
        """Write ``flat`` into one tensor per parameter (in :meth:`_tensors` order)."""
        k = 0
        with th.no_grad():
            for i, (tensors, transposed) in enumerate(self.entries):
                view = flat[self.offsets[i] : self.offsets[i + 1]].reshape(self.shapes[i])
                for j in range(len(tensors)):
                    part = view[j] if len(tensors) > 1 else view
                    into[k].copy_(th.from_numpy(np.ascontiguousarray(part.T if transposed else part)))
                    k += 1


class _Minibatch:
    """One minibatch's forward through the shared network and its heads, kept for the backward."""

    def __init__(self, net: _SharedNet, x: np.ndarray, actions: np.ndarray, head_rows: np.ndarray) -> None:
        self.hs = [x]
        self.latent = hidden_forward(net.weights, net.biases, x, self.hs)
        self.values = kernels.matmul(self.latent[1], net.value_w)[:, 0] + net.value_b[0]
        size = len(x)
        self.log_prob = np.empty(size, dtype=np.float32)
        self.entropy = np.empty(size, dtype=np.float32)
        #: ``(head, its rows, what its backward needs)`` for each head with samples here.
        self.present: list[tuple[int, np.ndarray, tuple[np.ndarray, ...]]] = []
        for h, (w, b, log_std) in enumerate(net.heads):
            where = np.flatnonzero(head_rows == h)
            if len(where) == 0:
                continue
            lat = self.latent[0][where]
            out = kernels.matmul(lat, w) + b
            if net.discrete[h]:
                # Categorical(logits): log p = logits - logsumexp(logits), as torch computes it.
                shifted = out - out.max(axis=1, keepdims=True)
                log_p = shifted - np.log(np.add.reduce(np.exp(shifted), axis=1, keepdims=True))
                p = np.exp(log_p)
                chosen = actions[where, 0].astype(np.int64)
                self.log_prob[where] = log_p[np.arange(len(where)), chosen]
                h_ent = -np.add.reduce(p * log_p, axis=1)
                self.entropy[where] = h_ent
                self.present.append((h, where, (lat, p, log_p, chosen, h_ent)))
            else:
                k = net.head_dims[h]
                inv_var = np.exp(-2.0 * log_std)
                diff = actions[where, :k] - out
                z2 = diff * diff * inv_var
                log_std_sum = np.add.reduce(log_std)
                self.log_prob[where] = -0.5 * np.add.reduce(z2, axis=1) - (log_std_sum + k * _LOG_SQRT_2PI)
                self.entropy[where] = k * (0.5 + _LOG_SQRT_2PI) + log_std_sum
                self.present.append((h, where, (lat, diff, inv_var, z2)))

    def backward(self, net: _SharedNet, d_log_prob: np.ndarray, d_value: np.ndarray, ent_coef: float) -> None:
        """The loss's gradient into ``net.grad``, given its gradient at the log-probabilities and
        values (the entropy term's, ``-ent_coef * mean(entropy)``, is added here)."""
        size = len(d_value)
        g = net.grad_views
        net.grad[net.group_starts[1] :] = 0.0  # heads without samples keep a zero gradient
        d_latent = np.zeros_like(self.latent)
        first_head = 2 * net.n_hidden + 2
        for h, where, saved in self.present:
            g_w, g_b, g_log_std = g[first_head + 3 * h], g[first_head + 3 * h + 1], g[first_head + 3 * h + 2]
            dl = d_log_prob[where]
            if net.discrete[h]:
                lat, p, log_p, chosen, h_ent = saved
                # d log p_a / d logits = onehot(a) - p; d H / d logits_j = -p_j (log p_j + H).
                d_out = -dl[:, None] * p
                d_out[np.arange(len(where)), chosen] += dl
                d_out += (ent_coef / size) * p * (log_p + h_ent[:, None])
            else:
                lat, diff, inv_var, z2 = saved
                d_out = dl[:, None] * diff * inv_var
                g_log_std[...] = np.add.reduce(dl[:, None] * (z2 - 1.0), axis=0) - ent_coef * len(where) / size
            g_w[...] = kernels.matmul(lat.T, d_out)
            g_b[...] = np.add.reduce(d_out, axis=0)
            d_latent[0, where] = kernels.matmul(d_out, net.heads_t[h])
        g[2 * net.n_hidden][...] = kernels.matmul(self.latent[1].T, d_value[:, None])
        g[2 * net.n_hidden + 1][...] = np.add.reduce(d_value)
        d_latent[1] = d_value[:, None] * net.value_w[:, 0]
        back = d_latent
        for layer in range(net.n_hidden - 1, -1, -1):
            back *= tanh_slope(self.hs[layer + 1])
            below = self.hs[layer]
            g[2 * layer][...] = kernels.matmul(below.T if layer == 0 else below.transpose(0, 2, 1), back)
            g[2 * layer + 1][...] = np.add.reduce(back, axis=1)
            if layer > 0:
                back = kernels.matmul(back, net.transposed[layer])


class FusedSharedUpdate:
    """Runs ``PPO.train`` for a :class:`~sb3_erp.common.policies.shared_policy.SharedMlpPolicy` on the model's
    (joint) rollout buffer, in numpy."""

    def train(self, policy: SharedMlpPolicy, buffer: RolloutBuffer, settings: PPOSettings, logger: Logger) -> int:
        """One PPO update of ``policy`` on the (joint) ``buffer``, as ``PPO.train`` does it.

        :param policy: the policy (it passes :func:`unsupported_reason`), its learning rate already set.
        :param buffer: the full rollout buffer, every task's rows.
        :param settings: the update's settings.
        :param logger: where the ``train/`` entries are recorded.
        :return: the updates made (what ``PPO.train`` adds to ``_n_updates``).
        """
        policy.set_training_mode(True)
        optimizer = policy.optimizer
        group = optimizer.param_groups[0]
        lr, (beta1, beta2), eps = float(group["lr"]), tuple(group["betas"]), float(group["eps"])
        net = _SharedNet(policy)
        net.load_adam(optimizer)
        data = rollout_data(buffer)
        d = policy.observation_space.shape[0]
        width = data.shape[1] - d - 3
        # Each row's head, from its one-hot task id (the last n_tasks inputs), as a last column.
        task_of_row = data[:, d - policy.n_tasks : d].argmax(axis=1)
        head_col = np.asarray(policy.head_of_task, dtype=np.float32)[task_of_row]
        data = np.concatenate([data, head_col[:, None]], axis=1)
        ent_coef, vf_coef, max_norm = settings.ent_coef, settings.vf_coef, settings.max_grad_norm

        def minibatch(rows: np.ndarray, advantages: np.ndarray) -> MinibatchTerms:
            size = rows.shape[0]
            old_log_prob, returns = rows[:, d + width], rows[:, d + width + 2]
            batch = _Minibatch(net, rows[:, :d], rows[:, d : d + width], rows[:, -1].astype(np.int64))
            error = batch.values - returns

            def step(d_log_prob: np.ndarray) -> None:
                batch.backward(net, d_log_prob, (2.0 * vf_coef / size) * error, ent_coef)
                net.adam_step([0, *(1 + h for h, _, _ in batch.present)], lr, beta1, beta2, eps, max_norm)

            return batch.log_prob - old_log_prob, error, -float(np.mean(batch.entropy)), step

        records, last_epoch, approx_kl_divs, n_updates = ppo_epochs(settings, data, d + width + 1, minibatch)
        net.write_back(optimizer)
        log_update(logger, policy, buffer, settings, records, last_epoch, approx_kl_divs)
        return n_updates
