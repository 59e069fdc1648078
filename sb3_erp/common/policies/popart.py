"""Per-task value normalisation (PopArt: van Hasselt et al. 2016; Hessel et al. 2019) for a
critic shared by several tasks."""

from __future__ import annotations

import numpy as np
import torch as th
from torch import nn


class PopArt(nn.Module):
    """Per-task return statistics and the affine output layer they renormalise.

    The critic's scalar output ``v`` becomes task ``k``'s normalised value ``W_k v + b_k`` and
    its value ``sigma_k (W_k v + b_k) + mu_k``. *ART*: ``mu_k``, ``sigma_k`` are the mean and
    standard deviation of every return of task ``k`` seen so far (Welford's merge of each
    update's returns, float64; ``sigma`` at least ``min_std``), and the value loss is taken in
    the normalised space, so every task's critic error counts on one scale. *POP*: when they
    change, ``W_k``, ``b_k`` are rescaled so that every value is preserved.

    :param n_tasks: number of tasks.
    :param min_std: the smallest ``sigma`` (tasks whose returns have not varied yet).
    """

    def __init__(self, n_tasks: int, min_std: float = 1e-2) -> None:
        super().__init__()
        if not min_std > 0:
            raise ValueError(f"popart_min_std must be > 0, got {min_std!r}")
        self.min_std = float(min_std)
        self.weight = nn.Parameter(th.ones(n_tasks))
        self.bias = nn.Parameter(th.zeros(n_tasks))
        self.register_buffer("mu", th.zeros(n_tasks, dtype=th.float64))
        self.register_buffer("sigma", th.ones(n_tasks, dtype=th.float64))
        self.register_buffer("m2", th.zeros(n_tasks, dtype=th.float64))
        self.register_buffer("count", th.zeros(n_tasks, dtype=th.float64))

    def forward(self, v: th.Tensor, tasks: th.Tensor) -> th.Tensor:
        """Values from the critic's output ``v`` (``(n,)`` or ``(n, 1)``) of samples of ``tasks``."""
        shape = v.shape
        v = v.reshape(-1)
        normalised = self.weight[tasks] * v + self.bias[tasks]
        return (self.sigma[tasks].to(v.dtype) * normalised + self.mu[tasks].to(v.dtype)).reshape(shape)

    def normalize(self, x: th.Tensor, tasks: th.Tensor) -> th.Tensor:
        """Values or returns ``x`` of samples of ``tasks`` in the normalised space."""
        return (x - self.mu[tasks].to(x.dtype)) / self.sigma[tasks].to(x.dtype)

    @th.no_grad()
    def update(self, returns: np.ndarray, tasks: np.ndarray) -> None:
        """Merge one update's ``returns`` into each of their task's statistics, then rescale the
        affine layer so that no value changes (POP).

        :param returns: the update's returns.
        :param tasks: each return's task.
        """
        for k in np.unique(tasks):
            batch = np.asarray(returns[tasks == k], dtype=np.float64)
            n, mean = float(len(batch)), float(batch.mean())
            m2 = float(((batch - mean) ** 2).sum())
            count, mu, old_m2 = float(self.count[k]), float(self.mu[k]), float(self.m2[k])
            total = count + n
            delta = mean - mu
            new_mu = mu + delta * n / total
            new_m2 = old_m2 + m2 + delta * delta * count * n / total
            old_sigma = float(self.sigma[k])
            new_sigma = max(float(np.sqrt(new_m2 / total)), self.min_std)
            w, b = float(self.weight[k]), float(self.bias[k])
            self.weight[k] = w * old_sigma / new_sigma
            self.bias[k] = (old_sigma * b + mu - new_mu) / new_sigma
            self.count[k], self.mu[k], self.m2[k], self.sigma[k] = total, new_mu, new_m2, new_sigma
