"""The paper's hyperparameters for the reachers, one name away from SB3's defaults."""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

from torch import nn

#: ``MultiTaskPPO`` keyword arguments of the paper's reacher protocol (ERP-BPNN and its
#: baselines): rl-zoo3's PPO hyperparameters for Reacher with the paper's rollout size (100 steps,
#: two 50-step episodes per env with ``make_reacher_tasks(n_envs=8)``), the jumpstart K_init = 20,
#: per-task reward normalisation and modules of three hidden layers of two tanh units.
#: ``hyperparams/reacher.yml`` holds the same values (a test keeps the two equal).
#: ``MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=8), **PAPER_HYPERPARAMS)``.
PAPER_HYPERPARAMS: MappingProxyType[str, Any] = MappingProxyType(
    {
        "jumpstart_iterations": 20,
        "normalize": True,
        "learning_rate": 1.04019e-4,
        "n_steps": 100,
        "batch_size": 32,
        "n_epochs": 5,
        "gamma": 0.9,
        "gae_lambda": 1.0,
        "clip_range": 0.3,
        "ent_coef": 7.52585e-08,
        "vf_coef": 0.950368,
        "max_grad_norm": 0.9,
        "policy_kwargs": MappingProxyType({"net_arch": (2, 2, 2), "activation_fn": nn.Tanh}),
    }
)
