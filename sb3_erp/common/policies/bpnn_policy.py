"""Multi-task actor-critic policies: BPNN modules behind SB3's ``ActorCriticPolicy`` interface."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution, make_proba_distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_erp.common.policies.bpnn import BPNN
from sb3_erp.common.policies.progressive import ProgressiveBPNN

#: The action spaces a task may have, each with SB3's distribution for it.
ACTION_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)


def check_action_space(space: spaces.Space, task: str) -> None:
    """Raise a ``TypeError`` naming ``task`` unless its actions have a head and distribution here:
    a flat Box (diagonal Gaussian), Discrete (categorical), 1-D MultiDiscrete (one categorical per
    dimension) or 1-D MultiBinary (Bernoulli).

    :param space: the task's action space.
    :param task: how to name the task in the error.
    """
    flat = isinstance(space, spaces.Discrete) or (isinstance(space, ACTION_SPACES) and len(space.shape) == 1)
    if not flat:
        raise TypeError(
            f"task {task}: action space {space} is not supported; tasks may act in a flat Box, Discrete, "
            "1-D MultiDiscrete or 1-D MultiBinary space (flatten it with a wrapper of your own)"
        )


def head_size(space: spaces.Space) -> int:
    """Outputs of a task's actor head: the Gaussian's mean, or the logits of its distribution."""
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.MultiDiscrete):
        return int(np.sum(space.nvec))
    return int(space.shape[0])  # Box (means) and MultiBinary (one logit per bit)


def _hidden_sizes(net_arch: list[int] | dict[str, list[int]]) -> tuple[list[int], list[int]]:
    if isinstance(net_arch, Mapping):
        unknown = set(net_arch) - {"pi", "vf"}
        if unknown or not {"pi", "vf"} <= set(net_arch):
            raise ValueError(f"net_arch as a dict needs exactly the keys 'pi' and 'vf', got {sorted(net_arch)}")
        return list(net_arch["pi"]), list(net_arch["vf"])
    return list(net_arch), list(net_arch)


class BPNNPolicy(ActorCriticPolicy):
    """Actor-critic policy made of two BPNNs (actor and critic), one module per task.

    ``predict(observation, task=i)`` acts with task ``i``'s head in its own action space; the
    task is an argument, never implied. For SB3's training machinery, ``set_task(i)`` selects the
    task whose head, action space and distribution ``forward``, ``evaluate_actions``,
    ``get_distribution`` and ``predict_values`` use, and makes
    exactly that task's parameters trainable: its actor and critic modules, heads and log-std, and
    the laterals coming into its modules, whose gradients are masked while laterals are frozen
    (:meth:`freeze_laterals`, the paper's jumpstart).
    Every other parameter has ``requires_grad=False`` and no gradient, so SB3's Adam (which skips
    parameters without a gradient) leaves both it and its moments untouched.

    :param observation_space: observation space shared by every task.
    :param action_space: action space of the task active at construction (``action_spaces[task]``).
    :param lr_schedule: learning rate schedule.
    :param net_arch: hidden sizes of every module, a list for both networks or ``dict(pi=..., vf=...)``;
        default ``[64, 64]``, SB3's ``MlpPolicy`` default (the paper's reacher modules are
        ``[2, 2, 2]``: :data:`sb3_erp.PAPER_HYPERPARAMS`).
    :param activation_fn: activation function (the paper: tanh).
    :param ortho_init: SB3's orthogonal initialisation (hidden ``sqrt(2)``, actor head 0.01, critic head 1).
    :param use_sde: not supported (state-dependent exploration needs one latent per task).
    :param log_std_init: initial value of every task's log standard deviation.
    :param full_std: unused (gSDE only); kept for SB3's constructor signature.
    :param use_expln: unused (gSDE only).
    :param squash_output: unused (gSDE only).
    :param features_extractor_class: features extractor, shared by all modules (default: flatten).
    :param features_extractor_kwargs: keyword arguments of the features extractor.
    :param share_features_extractor: share the features extractor between actor and critic.
    :param normalize_images: normalise image observations.
    :param optimizer_class: optimizer class (default Adam).
    :param optimizer_kwargs: optimizer keyword arguments (default ``eps=1e-5`` as SB3).
    :param action_spaces: one action space per task (flat Box, Discrete, 1-D MultiDiscrete or
        MultiBinary, each with SB3's distribution for it); default ``[action_space]`` (one task).
    :param lateral: lateral connections between modules; ``False`` gives independent actor-critic
        pairs (the RANDOM-MLP baseline).
    :param lateral_output: whether the output heads receive laterals too (as in progressive nets).
    :param lateral_init_gain: orthogonal gain of the lateral maps at initialisation; 0 starts them at zero.
    :param lateral_sources: subset laterals (off by default): each module receives laterals from
        the ``k`` modules before it in task order, cyclically, not from every other module
        (:mod:`sb3_erp.common.policies.bpnn`); the fused path then stacks only the modules a task reads.
    :param lateral_rank: low-rank laterals (off by default): the laterals into each layer of a
        module as one map ``A B`` of this rank (:mod:`sb3_erp.common.policies.bpnn`), computed factored
        on both paths.
    :param task: the task active at construction.
    :param growth: how the network grew by :meth:`with_task` (``MultiTaskPPO.add_task``):
        ``{"initial_tasks": n0, "in_dims": [...], "backward": bool}``, the modules built with
        the policy and the input size each later one reads (:mod:`sb3_erp.common.policies.progressive`);
        ``None``: not grown.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        use_sde: bool = False,
        log_std_init: float = 0.0,
        full_std: bool = True,
        use_expln: bool = False,
        squash_output: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        share_features_extractor: bool = True,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        action_spaces: Sequence[spaces.Space] | None = None,
        lateral: bool = True,
        lateral_output: bool = True,
        lateral_init_gain: float = math.sqrt(2),
        lateral_sources: int | None = None,
        lateral_rank: int | None = None,
        task: int = 0,
        growth: dict[str, Any] | None = None,
    ) -> None:
        if optimizer_kwargs is None and optimizer_class is th.optim.Adam:
            # SB3's default, plus foreach: one kernel per step for all of a task's small tensors.
            optimizer_kwargs = {"eps": 1e-5, "foreach": True}
        if use_sde:
            raise NotImplementedError("BPNNPolicy does not support gSDE (use_sde=True); use a Gaussian policy")
        action_spaces = [action_space] if action_spaces is None else list(action_spaces)
        for i, space in enumerate(action_spaces):
            check_action_space(space, str(i))
        if not 0 <= task < len(action_spaces):
            raise ValueError(f"task {task} out of range for {len(action_spaces)} tasks")
        if action_space != action_spaces[task]:
            raise ValueError(f"action_space {action_space} is not the space of task {task}: {action_spaces[task]}")
        # SB3's MlpPolicy width per module; the paper's [2, 2, 2] is PAPER_HYPERPARAMS' choice.
        net_arch = [64, 64] if net_arch is None else net_arch
        self.action_spaces = action_spaces
        self.lateral = lateral
        self.lateral_output = lateral_output
        self.lateral_init_gain = lateral_init_gain
        self.lateral_sources = lateral_sources
        self.lateral_rank = lateral_rank
        self.growth = None if growth is None else {**growth, "in_dims": list(growth["in_dims"])}
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            ortho_init=ortho_init,
            log_std_init=log_std_init,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            share_features_extractor=share_features_extractor,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )
        self.set_task(task)

    @property
    def n_tasks(self) -> int:
        """Number of tasks (modules)."""
        return len(self.action_spaces)

    @property
    def active_task(self) -> int:
        """Index of the selected task."""
        return int(self._active_task)

    @property
    def laterals_frozen(self) -> bool:
        """Whether the laterals stay frozen even for the selected task (the paper's jumpstart)."""
        return bool(self._laterals_frozen)

    def _build(self, lr_schedule: Schedule) -> None:
        pi_hidden, vf_hidden = _hidden_sizes(self.net_arch)
        initial = self.n_tasks if self.growth is None else int(self.growth["initial_tasks"])
        in_dims = [self.features_dim] if self.growth is None else list(self.growth["in_dims"])
        common = dict(
            n_tasks=initial,
            in_dim=in_dims[0],
            activation_fn=self.activation_fn,
            lateral=self.lateral,
            lateral_output=self.lateral_output,
            ortho_init=self.ortho_init,
            lateral_gain=self.lateral_init_gain,
            lateral_sources=self.lateral_sources,
            lateral_rank=self.lateral_rank,
        )
        heads = [head_size(s) for s in self.action_spaces]
        self.actor = BPNN(hidden=pi_hidden, out_dims=heads[:initial], head_gain=0.01, **common)
        self.critic = BPNN(hidden=vf_hidden, out_dims=[1] * initial, head_gain=1.0, **common)
        if self.growth is not None:
            grown = dict(
                in_dims=in_dims,
                lateral=self.lateral,
                lateral_output=self.lateral_output,
                backward=bool(self.growth.get("backward", False)),
                lateral_gain=self.lateral_init_gain,
                ortho_init=self.ortho_init,
            )
            self.actor = ProgressiveBPNN(self.actor, heads[initial:], head_gain=0.01, **grown)  # type: ignore[assignment]
            self.critic = ProgressiveBPNN(self.critic, [1] * (self.n_tasks - initial), head_gain=1.0, **grown)  # type: ignore[assignment]
        # A log-std per Box task; tasks with categorical or Bernoulli heads hold an empty one, so
        # that index k is always task k's.
        self.log_stds = nn.ParameterList(
            [
                nn.Parameter(th.full((s.shape[0],) if isinstance(s, spaces.Box) else (0,), float(self.log_std_init)))
                for s in self.action_spaces
            ]
        )
        self.action_dists = [make_proba_distribution(s) for s in self.action_spaces]
        # Buffers, so the selection and freezing travel with the state dict and are re-applied on load.
        self.register_buffer("_active_task", th.tensor(0, dtype=th.long))
        self.register_buffer("_laterals_frozen", th.tensor(False))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            action_spaces=self.action_spaces,
            lateral=self.lateral,
            lateral_output=self.lateral_output,
            lateral_init_gain=self.lateral_init_gain,
            lateral_sources=self.lateral_sources,
            lateral_rank=self.lateral_rank,
            task=self.active_task,
            growth=self.growth,
        )
        return data

    # --- growth ----------------------------------------------------------------------------

    @property
    def grown(self) -> bool:
        """Whether tasks were added to the policy after it was built (:meth:`with_task`)."""
        return self.growth is not None

    def with_task(self, action_space: spaces.Space, input_size: int | None = None, backward: bool = False) -> BPNNPolicy:
        """This policy with one more task: a new actor and critic module and head for
        ``action_space``, reading the input's first ``input_size`` entries (default: the current
        input; larger grows it), its log-std; every existing tensor and its Adam state carried
        over as they are, so every existing task's outputs are unchanged bit for bit.

        :param action_space: the new task's action space.
        :param input_size: the input size the new module reads (at least the current one).
        :param backward: laterals from the new module into the existing ones, zero at the start
            and trained with the existing tasks (set once, at a model's first addition).
        """
        check_action_space(action_space, str(self.n_tasks))
        size = self.features_dim if input_size is None else int(input_size)
        if size < self.features_dim:
            raise ValueError(f"the input only grows: {size} < {self.features_dim}")
        if self.growth is not None and bool(self.growth.get("backward", False)) != bool(backward):
            raise ValueError(f"this network's backward laterals were set to {self.growth['backward']} at its first addition")
        growth = self.growth or {"initial_tasks": self.n_tasks, "in_dims": [self.features_dim], "backward": bool(backward)}
        growth = {**growth, "in_dims": [*growth["in_dims"], size]}
        kwargs = self._get_constructor_parameters()
        kwargs.update(action_spaces=[*self.action_spaces, action_space], growth=growth, task=self.active_task)
        if size != self.features_dim:
            kwargs["observation_space"] = spaces.Box(-np.inf, np.inf, (size,), dtype=self.observation_space.dtype)
        kwargs["lr_schedule"] = self._dummy_schedule
        new = type(self)(**kwargs).to(self.device)
        renamed = {} if self.growth is not None else {"actor.": "actor.base.", "critic.": "critic.base."}

        def rename(key: str) -> str:
            for old, to in renamed.items():
                if key.startswith(old):
                    return to + key[len(old) :]
            return key

        state = new.state_dict()
        for key, value in self.state_dict().items():
            if state[rename(key)].shape != value.shape:
                raise RuntimeError(f"{key}: shape {tuple(value.shape)} became {tuple(state[rename(key)].shape)}")
            state[rename(key)] = value.clone()
        new.load_state_dict(state)
        # Adam's state of every existing tensor, moved to the same tensor of the new policy.
        params = dict(new.named_parameters())
        for name, p in self.named_parameters():
            if p in self.optimizer.state:
                new.optimizer.state[params[rename(name)]] = {
                    k: v.clone() if th.is_tensor(v) else v for k, v in self.optimizer.state[p].items()
                }
        for new_group, group in zip(new.optimizer.param_groups, self.optimizer.param_groups):
            new_group["lr"] = group["lr"]
        return new

    # --- task selection and freezing -------------------------------------------------------

    def set_task(self, task: int) -> None:
        """Select ``task`` for the SB3 methods and make exactly its parameters trainable.

        :param task: task index.
        """
        if not 0 <= task < self.n_tasks:
            raise ValueError(f"task {task} out of range for {self.n_tasks} tasks")
        self._active_task.fill_(task)
        self.action_space = self.action_spaces[task]
        self.action_dist = self.action_dists[task]
        self._apply_freezing()

    def freeze_laterals(self, frozen: bool = True) -> None:
        """Keep every lateral frozen even for the selected task (``True``), or train the selected task's.

        Frozen laterals get no gradient, so with Adam (no weight decay) and moments still at zero
        they cannot move; freezing laterals that have been trained is refused.

        :param frozen: whether laterals are frozen.
        """
        if frozen and self.lateral:
            if any(group.get("weight_decay", 0) for group in self.optimizer.param_groups):
                raise ValueError("laterals cannot be frozen with weight decay: the decay would still move them")
            for net in (self.actor, self.critic):
                net.freeze_laterals(True, self.optimizer)  # raises if their moments are not zero
        self._laterals_frozen.fill_(frozen)
        self._apply_freezing()

    def trainable_parameters(self, task: int | None = None) -> Iterator[nn.Parameter]:
        """The parameters that train with ``task`` (default: the active task) in the current phase.

        :param task: task index.
        """
        task = self.active_task if task is None else task
        yield from self.actor.task_parameters(task)
        yield from self.critic.task_parameters(task)
        if self.log_stds[task].numel():  # categorical and Bernoulli heads have none
            yield self.log_stds[task]
        yield from self.features_extractor.parameters()

    def _apply_freezing(self) -> None:
        for p in self.parameters():
            p.requires_grad_(False)
            p.grad = None
        for p in self.trainable_parameters():
            p.requires_grad_(True)
        for net in (self.actor, self.critic):
            net.freeze_laterals(self.laterals_frozen)

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True, assign: bool = False) -> Any:
        result = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self.set_task(self.active_task)
        return result

    # --- SB3 interface ---------------------------------------------------------------------

    def check_task(self, task: int | None) -> int:
        """``task`` as an index; ``None`` only for a one-task policy.

        :param task: task index, or ``None``.
        """
        if task is None:
            if self.n_tasks == 1:
                return 0
            raise ValueError(f"this policy has {self.n_tasks} tasks: pass task= (an index in 0..{self.n_tasks - 1})")
        if isinstance(task, (bool, np.bool_)) or not isinstance(task, (int, np.integer)) or not 0 <= task < self.n_tasks:
            raise ValueError(f"task must be an index in 0..{self.n_tasks - 1}, got {task!r}")
        return int(task)

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        task: int | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict`` for one task: its head, its log-std, actions clipped to its space.

        The observation goes to the network as given (already normalised, if the task's env is;
        ``MultiTaskPPO.predict`` takes raw observations and normalises them).

        :param observation: one observation or a batch (``(n, *observation shape)``).
        :param state: unused (no recurrent state); returned as given.
        :param episode_start: unused.
        :param deterministic: the distribution's mean instead of a sample.
        :param task: task index; required when the policy has more than one task.
        :return: the actions (in the task's action space) and ``state``.
        """
        task = self.check_task(task)
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            return super().predict(observation, state, episode_start, deterministic)  # SB3's error for Gym's API
        self.set_training_mode(False)
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        space = self.action_spaces[task]
        with th.no_grad():
            features = super(ActorCriticPolicy, self).extract_features(obs_tensor, self.pi_features_extractor)
            # A distribution object of its own: the task's shared one may be mid-rollout.
            distribution = self._task_distribution(make_proba_distribution(space), features, task)
            actions = distribution.get_actions(deterministic=deterministic)
        actions = actions.cpu().numpy().reshape((-1, *space.shape))
        if isinstance(space, spaces.Box):
            actions = np.clip(actions, space.low, space.high)
        if not vectorized_env:
            actions = actions.squeeze(axis=0)
        return actions, state

    @property
    def log_std(self) -> nn.Parameter:  # type: ignore[override]
        if not isinstance(self.action_space, spaces.Box):
            raise AttributeError("the active task's head is not Gaussian")  # so SB3 logs no train/std
        return self.log_stds[self.active_task]

    def _task_distribution(self, distribution: Distribution, pi_features: th.Tensor, task: int) -> Distribution:
        head = self.actor(pi_features, task)
        if isinstance(distribution, DiagGaussianDistribution):
            return distribution.proba_distribution(head, self.log_stds[task])
        return distribution.proba_distribution(action_logits=head)  # type: ignore[call-arg]

    def _distribution(self, pi_features: th.Tensor, task: int | None = None) -> Distribution:
        if task is None or task == self.active_task:
            return self._task_distribution(self.action_dist, pi_features, self.active_task)
        return self._task_distribution(make_proba_distribution(self.action_spaces[task]), pi_features, task)

    def _task_or_active(self, task: int | None) -> int:
        """``task`` checked, or SB3's (the one :meth:`set_task` selected) when ``None``."""
        return self.active_task if task is None else self.check_task(task)

    def _features(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        features = self.extract_features(obs)
        return (features, features) if self.share_features_extractor else features

    # SB3's interface: SB3 calls these without a task (the one set_task selected); a caller may name it.

    def forward(
        self, obs: th.Tensor, deterministic: bool = False, task: int | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """SB3's ``forward``: actions, values and log-probabilities of ``task``'s head.

        :param obs: observations.
        :param deterministic: the distribution's mean instead of a sample.
        :param task: task index (default: the task :meth:`set_task` selected, as SB3 calls it).
        """
        task = self._task_or_active(task)
        pi_features, vf_features = self._features(obs)
        values = self.critic(vf_features, task)
        distribution = self._distribution(pi_features, task)
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        return actions.reshape((-1, *self.action_spaces[task].shape)), values, log_prob

    def evaluate_actions(
        self, obs: PyTorchObs, actions: th.Tensor, task: int | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """SB3's ``evaluate_actions``: values, log-probabilities of ``actions`` and entropy.

        :param obs: observations.
        :param actions: actions in ``task``'s space.
        :param task: task index (default: the task :meth:`set_task` selected, as SB3 calls it).
        """
        task = self._task_or_active(task)
        pi_features, vf_features = self._features(obs)
        distribution = self._distribution(pi_features, task)
        return self.critic(vf_features, task), distribution.log_prob(actions), distribution.entropy()

    def get_distribution(self, obs: PyTorchObs, task: int | None = None) -> Distribution:
        """SB3's ``get_distribution`` for ``task``'s head.

        :param obs: observations.
        :param task: task index (default: the task :meth:`set_task` selected, as SB3 calls it).
        """
        task = self._task_or_active(task)
        return self._distribution(super(ActorCriticPolicy, self).extract_features(obs, self.pi_features_extractor), task)

    def predict_values(self, obs: PyTorchObs, task: int | None = None) -> th.Tensor:
        """SB3's ``predict_values`` by ``task``'s critic.

        :param obs: observations.
        :param task: task index (default: the task :meth:`set_task` selected, as SB3 calls it).
        """
        task = self._task_or_active(task)
        return self.critic(super(ActorCriticPolicy, self).extract_features(obs, self.vf_features_extractor), task)


class IndependentMlpPolicy(BPNNPolicy):
    """One independent actor-critic MLP pair per task: :class:`BPNNPolicy` without laterals (RANDOM-MLP).

    Takes the parameters of :class:`BPNNPolicy`; ``lateral`` defaults to ``False``.
    """

    def __init__(self, *args: Any, lateral: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, lateral=lateral, **kwargs)
