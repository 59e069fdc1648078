"""Which policies and training settings the fused updates take, and why they decline the others
(then SB3's own ``train`` runs)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from sb3_erp.common.multitask.buffers import FastRolloutBuffer
from sb3_erp.mt_ppo.fused.update import PPOSettings

if TYPE_CHECKING:
    # The algorithm these serve, named by SB3's class: the fused path does not import its owner.
    from stable_baselines3 import PPO


def unsupported_reason(model: PPO) -> str | None:
    """Why the fused update cannot run ``model``'s update exactly, or ``None`` if it can.

    :param model: the algorithm.
    """
    from sb3_erp.common.policies.bpnn_policy import BPNNPolicy

    policy = model.policy
    if not isinstance(policy, BPNNPolicy):
        return f"policy {type(policy).__name__} is not a BPNNPolicy"
    if policy.grown:
        return "a network grown by add_task (the fused path stacks the modules of one network as built)"
    others = [str(s) for s in policy.action_spaces if not isinstance(s, (spaces.Box, spaces.Discrete))]
    if others:
        return f"tasks with action spaces {others} (the fused path has Gaussian and categorical heads)"
    for name in ("evaluate_actions", "_distribution", "forward", "extract_features", "_features"):
        if getattr(type(policy), name) is not getattr(BPNNPolicy, name):
            return f"{type(policy).__name__} overrides {name}"
    if policy.activation_fn is not nn.Tanh:
        return f"activation {policy.activation_fn.__name__} (the fused update has tanh only)"
    if not isinstance(policy.features_extractor, FlattenExtractor) or not policy.share_features_extractor:
        return "a features extractor other than a shared FlattenExtractor"
    if policy.actor.hidden != policy.critic.hidden:
        return f"actor and critic of different sizes ({policy.actor.hidden} and {policy.critic.hidden})"
    return training_unsupported_reason(model)


def training_unsupported_reason(model: PPO) -> str | None:
    """What of ``model``'s training, whatever its policy, the fused updates do not reproduce
    (value clipping, an optimizer other than plain single-group Adam, squashed actions, another
    rollout buffer, parameters off float32 CPU), or ``None``.

    :param model: the algorithm.
    """
    policy = model.policy
    if model.clip_range_vf is not None:
        return "value function clipping (clip_range_vf)"
    optimizer = policy.optimizer
    if type(optimizer) is not th.optim.Adam or len(optimizer.param_groups) != 1:
        return f"optimizer {type(optimizer).__name__} (the fused update has Adam with one parameter group)"
    group = optimizer.param_groups[0]
    for key, plain in (("weight_decay", 0), ("amsgrad", False), ("maximize", False)):
        if group.get(key, plain) != plain:
            return f"Adam with {key}={group[key]}"
    if policy.squash_output:
        return "squashed actions"
    if type(model.rollout_buffer) not in (RolloutBuffer, FastRolloutBuffer):
        return f"rollout buffer {type(model.rollout_buffer).__name__}"
    if any(p.dtype != th.float32 or p.device.type != "cpu" for p in policy.parameters()):
        return "parameters that are not float32 on the CPU"
    return None


def fused_train(model: PPO, update: Callable[..., int], buffer: RolloutBuffer, **kwargs: Any) -> None:
    """``PPO.train``'s bookkeeping around a fused ``update`` of ``buffer``: the learning rate and
    clip range of this point of the schedule in, the update count and its log entry out.

    :param model: the algorithm.
    :param update: the fused update (``FusedPPOUpdate.train``, ``FusedSharedUpdate.train``).
    :param buffer: the rollout buffer to train on.
    :param kwargs: the update's other keyword arguments.
    """
    model._update_learning_rate(model.policy.optimizer)
    settings = PPOSettings.of(model, model.clip_range(model._current_progress_remaining))  # type: ignore[operator]
    model._n_updates += update(model.policy, buffer, settings, model.logger, **kwargs)
    model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
