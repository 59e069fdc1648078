"""The MTPPO baseline's policy: one actor-critic MLP shared by every task, a one-hot task id in its input."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution, make_proba_distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_erp.common.policies.bpnn_policy import check_action_space, head_size
from sb3_erp.common.policies.popart import PopArt


def _layer_norm_mlp(mlp: nn.Sequential, activation_fn: type[nn.Module]) -> nn.Sequential:
    """``mlp`` (SB3's ``Linear``-activation pairs) with a ``LayerNorm`` before each activation and
    no bias on the ``Linear`` layers (the norm's own shift replaces it)."""
    layers: list[nn.Module] = []
    for module in mlp:
        if isinstance(module, nn.Linear):
            layers += [nn.Linear(module.in_features, module.out_features, bias=False), nn.LayerNorm(module.out_features)]
        else:
            layers.append(activation_fn())
    return nn.Sequential(*layers)


class SharedMlpPolicy(ActorCriticPolicy):
    """One actor and one critic MLP shared by every task, the MTPPO baseline of garage and
    Meta-World: the input is the task's observation followed by a one-hot task id (the model
    appends it), and each distinct action space has its own output head (tasks with equal
    spaces share one), with SB3's distribution for it.

    Everything trains on every task: ``MultiTaskPPO`` with this policy collects a rollout of
    every task each iteration and makes one PPO update on all of them together.
    ``evaluate_actions`` routes each sample to its task's head by the one-hot id, so a minibatch
    may mix tasks; actions of narrower heads are read from the first columns of padded actions.

    :param observation_space: the shared input space, the one-hot task id in its last ``n_tasks`` values.
    :param action_space: the action space of the task active at construction.
    :param lr_schedule: learning rate schedule.
    :param net_arch: hidden sizes (SB3's ``net_arch``, a list or ``dict(pi=..., vf=...)``);
        default ``[64, 64]``, garage's MTPPO MT10 example.
    :param activation_fn: activation (default tanh, as garage's example).
    :param ortho_init: SB3's orthogonal initialisation.
    :param log_std_init: initial log standard deviation of every Gaussian head.
    :param action_spaces: one action space per task.
    :param task: the task active at construction.
    :param critic_layer_norm: a ``LayerNorm`` between each hidden ``Linear`` of the critic and
        its activation (those ``Linear`` without bias, which the norm would cancel), TOPPO's
        critic: one task's large returns then cannot push the shared hidden units' scale.
    :param popart: per-task value normalisation (:class:`~sb3_erp.common.policies.popart.PopArt`): the
        value head's output goes through a per-task affine layer whose returns' statistics the
        update keeps, and the value loss is taken in the normalised space.
    :param popart_min_std: PopArt's smallest standard deviation.
    :param log_std_per_task: one log standard deviation per task (TOPPO's, Tianshou's per-task
        ``sigma_param``) instead of one per head, which tasks of equal action spaces share: each
        task then sets its own exploration noise. Gaussian heads only.
    :param kwargs: any other argument of SB3's ``ActorCriticPolicy`` (gSDE is not supported).
    """

    #: The model appends a one-hot task id to every observation for this policy.
    task_id_inputs = True

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        log_std_init: float = 0.0,
        action_spaces: Sequence[spaces.Space] | None = None,
        task: int = 0,
        critic_layer_norm: bool = False,
        popart: bool = False,
        popart_min_std: float = 1e-2,
        log_std_per_task: bool = False,
        **kwargs: Any,
    ) -> None:
        self.log_std_per_task = bool(log_std_per_task)
        self.critic_layer_norm = bool(critic_layer_norm)
        self.use_popart = bool(popart)
        self.popart_min_std = float(popart_min_std)
        if kwargs.get("use_sde"):
            raise NotImplementedError("SharedMlpPolicy does not support gSDE (use_sde=True)")
        action_spaces = [action_space] if action_spaces is None else list(action_spaces)
        for i, space in enumerate(action_spaces):
            check_action_space(space, str(i))
        if not 0 <= task < len(action_spaces):
            raise ValueError(f"task {task} out of range for {len(action_spaces)} tasks")
        self.action_spaces = action_spaces
        #: Distinct action spaces, in order of first use; ``head_of_task[k]`` is task k's head.
        self.head_spaces: list[spaces.Space] = []
        self.head_of_task: list[int] = []
        for space in action_spaces:
            if space not in self.head_spaces:
                self.head_spaces.append(space)
            self.head_of_task.append(self.head_spaces.index(space))
        if self.log_std_per_task and not all(isinstance(s, spaces.Box) for s in action_spaces):
            others = sorted({type(s).__name__ for s in action_spaces if not isinstance(s, spaces.Box)})
            raise ValueError(f"log_std_per_task needs Gaussian heads (Box action spaces), got {others}")
        self._task = task
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=[64, 64] if net_arch is None else net_arch,
            activation_fn=activation_fn,
            ortho_init=ortho_init,
            log_std_init=log_std_init,
            **kwargs,
        )
        self.set_task(task)

    @property
    def n_tasks(self) -> int:
        """Number of tasks."""
        return len(self.action_spaces)

    @property
    def active_task(self) -> int:
        """The task whose head ``forward`` (the rollouts) uses."""
        return self._task

    def _build(self, lr_schedule: Schedule) -> None:
        self._build_mlp_extractor()
        if self.critic_layer_norm:
            self.mlp_extractor.value_net = _layer_norm_mlp(self.mlp_extractor.value_net, self.activation_fn)
        #: Per-task value normalisation (``popart=True``), else ``None``.
        self.popart: PopArt | None = PopArt(len(self.action_spaces), self.popart_min_std) if self.use_popart else None
        latent_pi = self.mlp_extractor.latent_dim_pi
        self.action_nets = nn.ModuleList(nn.Linear(latent_pi, head_size(s)) for s in self.head_spaces)
        # One log-std per head, or per task (log_std_per_task): log_stds[self._log_std_of[k]] is task k's.
        self._log_std_of = list(range(self.n_tasks)) if self.log_std_per_task else list(self.head_of_task)
        # With per-task log-stds: each head's tasks, and each task's place among its head's.
        heads = range(len(self.head_spaces))
        self._head_members = [[k for k, h in enumerate(self.head_of_task) if h == head] for head in heads]
        self._place_in_head = [self._head_members[h].index(k) for k, h in enumerate(self.head_of_task)]
        owners = self.action_spaces if self.log_std_per_task else self.head_spaces
        self.log_stds = nn.ParameterList(
            nn.Parameter(th.full((s.shape[0],) if isinstance(s, spaces.Box) else (0,), float(self.log_std_init)))
            for s in owners
        )
        self.head_dists = [make_proba_distribution(s) for s in self.head_spaces]
        self.value_net = nn.Linear(self.mlp_extractor.latent_dim_vf, 1)
        if self.ortho_init:
            gains = {self.features_extractor: math.sqrt(2), self.mlp_extractor: math.sqrt(2), self.value_net: 1.0}
            gains.update({net: 0.01 for net in self.action_nets})
            for module, gain in gains.items():
                module.apply(lambda m, gain=gain: self.init_weights(m, gain=gain))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            action_spaces=self.action_spaces,
            task=self.active_task,
            critic_layer_norm=self.critic_layer_norm,
            popart=self.use_popart,
            popart_min_std=self.popart_min_std,
            log_std_per_task=self.log_std_per_task,
        )
        return data

    def set_task(self, task: int) -> None:
        """Select the task whose head the rollouts use (every parameter trains with every task).

        :param task: task index.
        """
        if not 0 <= task < self.n_tasks:
            raise ValueError(f"task {task} out of range for {self.n_tasks} tasks")
        self._task = int(task)
        self.action_space = self.action_spaces[task]
        self.action_dist = self.head_dists[self.head_of_task[task]]

    def freeze_laterals(self, frozen: bool = True) -> None:
        """No laterals to freeze (kept so ``MultiTaskPPO`` treats every policy alike)."""

    @property
    def log_std(self) -> nn.Parameter:  # type: ignore[override]
        head = self.head_of_task[self.active_task]
        if not isinstance(self.head_spaces[head], spaces.Box):
            raise AttributeError("the active task's head is not Gaussian")
        return self.log_stds[self._log_std_of[self.active_task]]

    def _head_distribution(
        self, head: int, latent_pi: th.Tensor, distribution: Distribution | None = None, log_std: th.Tensor | None = None
    ) -> Distribution:
        """Head ``head``'s distribution at ``latent_pi``, with ``log_std`` (a row's or every row's;
        default: the head's own, which only a policy without per-task log-stds has)."""
        distribution = self.head_dists[head] if distribution is None else distribution
        out = self.action_nets[head](latent_pi)
        if isinstance(distribution, DiagGaussianDistribution):
            return distribution.proba_distribution(out, self.log_stds[head] if log_std is None else log_std)
        return distribution.proba_distribution(action_logits=out)  # type: ignore[call-arg]

    def _task_log_std(self, task: int) -> th.Tensor:
        return self.log_stds[self._log_std_of[task]]

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Distribution:
        task = self.active_task
        return self._head_distribution(self.head_of_task[task], latent_pi, log_std=self._task_log_std(task))

    def tasks_of(self, obs: th.Tensor) -> th.Tensor:
        """Each sample's task, from the one-hot id in the last ``n_tasks`` inputs."""
        return obs[:, -self.n_tasks :].argmax(dim=1)

    def _task_values(self, values: th.Tensor, obs: th.Tensor) -> th.Tensor:
        """The critic's output as each sample's value (through PopArt's per-task layer, if any)."""
        return values if self.popart is None else self.popart(values, self.tasks_of(obs))

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        actions, values, log_prob = super().forward(obs, deterministic)
        return actions, self._task_values(values, obs), log_prob

    def predict_values(self, obs: PyTorchObs) -> th.Tensor:
        return self._task_values(super().predict_values(obs), obs)  # type: ignore[arg-type]

    def evaluate_actions(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        features = self.extract_features(obs)
        if self.share_features_extractor:
            latent_pi, latent_vf = self.mlp_extractor(features)
        else:
            latent_pi = self.mlp_extractor.forward_actor(features[0])
            latent_vf = self.mlp_extractor.forward_critic(features[1])
        values = self._task_values(self.value_net(latent_vf), obs)  # type: ignore[arg-type]
        tasks = self.tasks_of(obs)  # type: ignore[arg-type]
        heads = th.as_tensor(self.head_of_task, device=obs.device)[tasks]  # type: ignore[union-attr]
        actions = actions.reshape(len(latent_pi), -1)
        log_prob = th.zeros(len(latent_pi), device=latent_pi.device)
        entropy = th.zeros(len(latent_pi), device=latent_pi.device)
        for head, space in enumerate(self.head_spaces):
            rows = (heads == head).nonzero(as_tuple=True)[0]
            if len(rows) == 0:
                continue
            log_std = None
            if self.log_std_per_task:  # each row its task's: the head's tasks' stacked, picked by task
                place = th.as_tensor(self._place_in_head, device=obs.device)[tasks[rows]]  # type: ignore[union-attr]
                log_std = th.stack([self.log_stds[k] for k in self._head_members[head]])[place]
            distribution = self._head_distribution(head, latent_pi[rows], log_std=log_std)
            own = actions[rows, : get_action_dim(space)]  # narrower actions sit in the first columns
            if isinstance(space, spaces.Discrete):
                own = own[:, 0].long()
            log_prob = log_prob.index_put((rows,), distribution.log_prob(own))
            entropy = entropy.index_put((rows,), distribution.entropy())
        return values, log_prob, entropy

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        task: int | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict`` for ``task``: ``observation`` without the task id (it is appended here).

        :param observation: one observation or a batch, in the model's input layout without the id.
        :param state: unused; returned as given.
        :param episode_start: unused.
        :param deterministic: the distribution's mode instead of a sample.
        :param task: task index; required when there is more than one task.
        """
        if task is None:
            if self.n_tasks != 1:
                raise ValueError(f"this policy has {self.n_tasks} tasks: pass task= (an index in 0..{self.n_tasks - 1})")
            task = 0
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        one_hot = np.zeros((len(batch), self.n_tasks), dtype=np.float32)
        one_hot[:, task] = 1.0
        self.set_training_mode(False)
        obs_tensor, _ = self.obs_to_tensor(np.concatenate([batch, one_hot], axis=1))
        space = self.action_spaces[task]
        with th.no_grad():
            features = super(ActorCriticPolicy, self).extract_features(obs_tensor, self.pi_features_extractor)
            latent_pi = self.mlp_extractor.forward_actor(features)
            head = self.head_of_task[task]
            distribution = self._head_distribution(head, latent_pi, make_proba_distribution(space), self._task_log_std(task))
            actions = distribution.get_actions(deterministic=deterministic).cpu().numpy().reshape((-1, *space.shape))
        if isinstance(space, spaces.Box):
            actions = np.clip(actions, space.low, space.high)
        return (actions[0] if single else actions), state
