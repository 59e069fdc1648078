"""PPO's update with the options published multi-task PPO results depend on.

SB3's ``PPO.train`` (and the fused updates, which reproduce it) is one setting of each of these;
the multi-task PPO of TOPPO (NAIVlab/TOPPO, on Tianshou) and CleanRL's PPO use others:

* ``value_clip_loss``: with ``clip_range_vf`` set, SB3 takes the squared error of the clipped
  prediction, ``(R - clip(V))^2``; PPO2, Tianshou and CleanRL the larger of the clipped and
  unclipped errors, ``max((R - V)^2, (R - clip(V))^2)`` (``"max"``), so clipping only ever
  *limits* the critic's step (``"sb3"`` also pulls a clipped prediction's gradient to zero).
* ``advantage_normalization``: per minibatch (SB3, ``"minibatch"``), or each task's samples of
  the minibatch apart (``"task"``, TOPPO): one task's advantages, hundreds of times another's
  on Meta-World's unnormalised rewards, then no longer decide the whole minibatch's scale.
* ``recompute_advantages``: GAE with the current critic before every epoch after the first
  (Tianshou's ``recompute_advantage``), its values also the value clipping's reference, as
  there; truncated episodes' bootstrap values are recomputed too.
* ``minibatch_sampling``: a random permutation cut into minibatches (SB3, ``"mixed"``), or
  minibatches that each hold every task's share of the rollout (``"stratified"``, TOPPO's:
  per-task permutations, quotas by largest remainder, as many minibatches as every task fills).

:func:`ppo_update` runs SB3's loop (its losses, logging keys, ``target_kl`` stop,
``clip_grad_norm_``, the policy's optimizer) with these; with SB3's settings of all four it
draws the same permutations and computes the same losses as ``PPO.train``
(``tests/test_ppo_update.py``). A policy with per-task value normalisation (``popart``, see
:class:`~sb3_erp.common.policies.shared_policy.SharedMlpPolicy`) gets its statistics updated first and
its value loss taken in the normalised space.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.utils import explained_variance

from sb3_erp.common.multitask.buffers import gae

if TYPE_CHECKING:
    from stable_baselines3 import PPO

VALUE_CLIP_LOSSES = ("sb3", "max")
ADVANTAGE_NORMALIZATIONS = ("minibatch", "task")
MINIBATCH_SAMPLINGS = ("mixed", "stratified")


@dataclass(frozen=True)
class UpdateOptions:
    """How :func:`ppo_update` differs from ``PPO.train`` (the defaults are SB3's)."""

    value_clip_loss: str = "sb3"
    advantage_normalization: str = "minibatch"
    recompute_advantages: bool = False
    minibatch_sampling: str = "mixed"

    def __post_init__(self) -> None:
        for name, allowed in (
            ("value_clip_loss", VALUE_CLIP_LOSSES),
            ("advantage_normalization", ADVANTAGE_NORMALIZATIONS),
            ("minibatch_sampling", MINIBATCH_SAMPLINGS),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {list(allowed)}, got {getattr(self, name)!r}")
        if not isinstance(self.recompute_advantages, bool):
            raise ValueError(f"recompute_advantages must be true or false, got {self.recompute_advantages!r}")

    @property
    def is_sb3(self) -> bool:
        """Whether every option is SB3's (``PPO.train``, or the fused update, runs instead)."""
        return self == UpdateOptions()

    def changed(self) -> dict[str, Any]:
        """The options set away from SB3's."""
        default = UpdateOptions()
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(default, f.name)}


@dataclass
class TaskRollout:
    """One task's filled rollout buffer and what GAE needs after its last step."""

    task: int  #: the task's index (its row's group for per-task options)
    buffer: RolloutBuffer
    last_obs: np.ndarray  #: the observations after the last step (SB3's ``_last_obs``)
    last_dones: np.ndarray  #: whether each env's last step ended an episode


def value_loss(
    values: th.Tensor, old_values: th.Tensor, returns: th.Tensor, clip_range_vf: float | None, mode: str
) -> th.Tensor:
    """PPO's value loss: the mean squared error, with the value clipping of ``mode`` (see the module).

    :param values: the critic's predictions.
    :param old_values: the predictions the clipping is relative to.
    :param returns: the targets.
    :param clip_range_vf: how far a prediction may move from ``old_values`` (``None``: no clipping).
    :param mode: ``"sb3"`` or ``"max"``.
    """
    if clip_range_vf is None:
        return ((returns - values) ** 2).mean()
    clipped = old_values + th.clamp(values - old_values, -clip_range_vf, clip_range_vf)
    if mode == "sb3":
        return ((returns - clipped) ** 2).mean()
    return th.max((returns - values) ** 2, (returns - clipped) ** 2).mean()


def normalize_advantages(advantages: th.Tensor, tasks: th.Tensor, mode: str) -> th.Tensor:
    """Advantages of one minibatch standardised as a whole (``"minibatch"``, SB3's) or each
    task's apart (``"task"``); a group of one sample is left as it is (SB3 #325).

    :param advantages: the minibatch's advantages.
    :param tasks: each sample's task.
    :param mode: ``"minibatch"`` or ``"task"``.
    """
    if mode == "minibatch":
        if len(advantages) <= 1:
            return advantages
        return (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    out = advantages.clone()
    for task in th.unique(tasks):
        rows = tasks == task
        if int(rows.sum()) > 1:
            part = advantages[rows]
            out[rows] = (part - part.mean()) / (part.std() + 1e-8)
    return out


def mixed_minibatches(n: int, batch_size: int) -> Iterator[np.ndarray]:
    """SB3's ``RolloutBuffer.get``: one permutation (numpy's global generator), cut in order."""
    indices = np.random.permutation(n)
    start = 0
    while start < n:
        yield indices[start : start + batch_size]
        start += batch_size


def stratified_minibatches(tasks: np.ndarray, batch_size: int, n_tasks: int) -> Iterator[np.ndarray]:
    """Minibatches of one composition: each task's quota of ``batch_size`` is its share of the
    rows (at least one for a task with rows, the slots left to the largest remainders), drawn
    from a permutation of its rows, until a task cannot fill its quota; each minibatch shuffled.

    :param tasks: each row's task.
    :param batch_size: rows per minibatch (at least the number of tasks with rows).
    :param n_tasks: the number of tasks.
    """
    per_task = [np.random.permutation(np.flatnonzero(tasks == k)) for k in range(n_tasks)]
    counts = np.array([len(rows) for rows in per_task], dtype=np.float64)
    present = counts > 0
    if int(present.sum()) > batch_size:
        raise ValueError(f"stratified minibatches of {batch_size} cannot hold {int(present.sum())} tasks")
    raw = counts / max(counts.sum(), 1.0) * batch_size
    quotas = np.zeros(n_tasks, dtype=np.int64)
    quotas[present] = np.maximum(np.floor(raw[present]).astype(np.int64), 1)
    left = batch_size - int(quotas.sum())
    if left > 0:
        remainder = raw - quotas
        remainder[~present] = -1.0
        quotas[np.argsort(-remainder, kind="stable")[:left]] += 1
    cursor = np.zeros(n_tasks, dtype=np.int64)
    while True:
        parts = []
        for k in np.flatnonzero(quotas):
            if cursor[k] + quotas[k] > len(per_task[k]):
                return  # every minibatch keeps one composition
            parts.append(per_task[k][cursor[k] : cursor[k] + quotas[k]])
            cursor[k] += quotas[k]
        yield np.random.permutation(np.concatenate(parts))


class _Rows:
    """Every part's buffer as flat rows (SB3's env-major order), actions padded to the widest."""

    def __init__(self, parts: Sequence[TaskRollout], device: th.device, joint: bool) -> None:
        # The joint (MTPPO) buffer's order is task-major then step-major, as the concatenated
        # buffer SB3's path trains on; one task's is SB3's env-major (the same permutations then
        # draw the same rows as SB3's).
        self.flat = _flat_joint if joint else _flat
        width = max(p.buffer.action_dim for p in parts)
        self.discrete = len(parts) == 1 and isinstance(parts[0].buffer.action_space, spaces.Discrete)
        obs, actions, tasks = [], [], []
        for part in parts:
            b = part.buffer
            n = b.buffer_size * b.n_envs
            obs.append(self.flat(b.observations).reshape(n, -1))
            a = np.zeros((n, width), dtype=np.float32)
            a[:, : b.action_dim] = self.flat(b.actions).reshape(n, -1)
            actions.append(a)
            tasks.append(np.full(n, part.task, dtype=np.int64))
        self.device = device
        self.obs = th.as_tensor(np.concatenate(obs), device=device)
        self.actions = th.as_tensor(np.concatenate(actions), device=device)
        self.tasks_np = np.concatenate(tasks)
        self.tasks = th.as_tensor(self.tasks_np, device=device)
        self.old_log_prob = th.as_tensor(np.concatenate([self.flat(p.buffer.log_probs) for p in parts]), device=device)
        self.set_targets([p.buffer.values for p in parts], [p.buffer.advantages for p in parts])

    def set_targets(self, values: list[np.ndarray], advantages: list[np.ndarray]) -> None:
        """The values the clipping starts from, the advantages and the returns (their sum)."""
        self.values_np = np.concatenate([self.flat(v) for v in values])
        adv = np.concatenate([self.flat(a) for a in advantages])
        self.old_values = th.as_tensor(self.values_np, device=self.device)
        self.advantages = th.as_tensor(adv, device=self.device)
        self.returns_np = adv + self.values_np
        self.returns = th.as_tensor(self.returns_np, device=self.device)

    def __len__(self) -> int:
        return len(self.tasks_np)


def _flat(array: np.ndarray) -> np.ndarray:
    """SB3's ``swap_and_flatten`` (then ``flatten`` for per-step scalars): ``(n_steps, n_envs, ...)``
    to ``(n_envs * n_steps, ...)``, env-major."""
    return array.swapaxes(0, 1).reshape(array.shape[0] * array.shape[1], *array.shape[2:])


def _flat_joint(array: np.ndarray) -> np.ndarray:
    """``(n_steps, n_envs, ...)`` to ``(n_steps * n_envs, ...)``, step-major (the joint buffer's rows)."""
    return array.reshape(array.shape[0] * array.shape[1], *array.shape[2:])


def _values(policy: Any, obs: np.ndarray, device: th.device, chunk: int = 25_000) -> np.ndarray:
    """The policy's (active task's) values of ``obs`` rows, as float32 numpy."""
    out = []
    with th.no_grad():
        for start in range(0, len(obs), chunk):
            out.append(policy.predict_values(th.as_tensor(obs[start : start + chunk], device=device)).cpu().numpy())
    return np.concatenate(out).reshape(-1).astype(np.float32)


def recomputed_targets(
    policy: Any, part: TaskRollout, gamma: float, gae_lambda: float, bootstrap: np.ndarray | None, device: th.device
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One part's values, advantages and truncation bootstraps by the current critic.

    The rewards the buffer holds include, at truncated steps, ``gamma`` times the value of the
    episode's last observation by the critic of the rollout (SB3 #633); ``bootstrap`` is that
    term as first computed here (``None``: compute it now, before any update), replaced by the
    current critic's. :return: values and advantages ``(n_steps, n_envs)``, and this call's bootstrap terms.
    """
    b = part.buffer
    steps, envs = b.buffer_size, b.n_envs
    values = _values(policy, b.observations.reshape(steps * envs, -1), device).reshape(steps, envs)
    last = _values(policy, np.asarray(part.last_obs, dtype=np.float32).reshape(envs, -1), device)
    rewards = b.rewards.copy()
    truncations = getattr(b, "truncations", [])
    now = np.zeros(len(truncations), dtype=np.float32)
    if truncations:
        terminal = np.stack([obs for _, _, obs in truncations]).astype(np.float32)
        now = gamma * _values(policy, terminal.reshape(len(truncations), -1), device)
        if bootstrap is not None:
            for (step, env, _), old, new in zip(truncations, bootstrap, now):
                rewards[step, env] += new - old
    advantages = gae(rewards, values, b.episode_starts, last, np.asarray(part.last_dones), gamma, gae_lambda)
    return values, advantages, now


class _Losses:
    """What ``PPO.train`` logs of one update's minibatches."""

    def __init__(self) -> None:
        self.entropy: list[float] = []
        self.policy_gradient: list[float] = []
        self.value: list[float] = []
        self.clip_fractions: list[float] = []
        self.approx_kl: list[float] = []
        self.last = th.zeros(())


def _minibatch_loss(
    model: PPO, rows: _Rows, batch: np.ndarray, options: UpdateOptions, clip_range: float, clip_range_vf: float | None
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """One minibatch's losses as ``PPO.train`` computes them, with ``options``:
    the policy, value and entropy losses, the log-probabilities and the old ones."""
    policy = model.policy
    index = th.as_tensor(batch, device=rows.device)
    actions = rows.actions[index]
    actions = actions.long().flatten() if rows.discrete else actions
    values, log_prob, entropy = policy.evaluate_actions(rows.obs[index], actions)
    values = values.flatten()
    tasks = rows.tasks[index]
    advantages = rows.advantages[index]
    if model.normalize_advantage:
        advantages = normalize_advantages(advantages, tasks, options.advantage_normalization)
    old_log_prob = rows.old_log_prob[index]
    ratio = th.exp(log_prob - old_log_prob)
    policy_loss = -th.min(advantages * ratio, advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
    returns, old_values = rows.returns[index], rows.old_values[index]
    popart = getattr(policy, "popart", None)
    if popart is not None:  # the loss in each task's normalised space
        values, returns, old_values = (popart.normalize(x, tasks) for x in (values, returns, old_values))
    v_loss = value_loss(values, old_values, returns, clip_range_vf, options.value_clip_loss)
    entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
    return policy_loss, v_loss, entropy_loss, log_prob, old_log_prob


def ppo_update(model: PPO, parts: Sequence[TaskRollout], options: UpdateOptions, n_tasks: int, joint: bool) -> None:
    """One PPO update of ``model.policy`` on ``parts`` (every task's rollout for MTPPO, the
    trained task's otherwise), as ``PPO.train`` with ``options``; logs SB3's ``train/`` keys.

    :param model: the algorithm (its PPO settings, schedules, logger and policy).
    :param parts: the rollouts; with more than one, the policy routes each row by its input.
    :param options: the update's options.
    :param n_tasks: the model's number of tasks (for stratified minibatches).
    :param joint: MTPPO's update on every task's rollout (rows in the order of SB3's joint
        buffer), else one task's (SB3's order).
    """
    if options.recompute_advantages and not all(hasattr(p.buffer, "truncations") for p in parts):
        raise ValueError(
            "recompute_advantages needs sb3_erp's FastRolloutBuffer (Box inputs, no rollout_buffer_class of your own)"
        )
    policy = model.policy
    policy.set_training_mode(True)
    model._update_learning_rate(policy.optimizer)
    progress = model._current_progress_remaining
    clip_range = model.clip_range(progress)  # type: ignore[operator]
    clip_range_vf = None if model.clip_range_vf is None else model.clip_range_vf(progress)  # type: ignore[operator]
    device = model.device
    rows = _Rows(parts, device, joint)
    popart = getattr(policy, "popart", None)
    if popart is not None:
        popart.update(rows.returns_np, rows.tasks_np)
    bootstraps: list[np.ndarray | None] = [None] * len(parts)
    if options.recompute_advantages:
        for i, part in enumerate(parts):
            bootstraps[i] = recomputed_targets(policy, part, model.gamma, model.gae_lambda, None, device)[2]
    losses = _Losses()
    continue_training = True
    for epoch in range(model.n_epochs):
        if epoch > 0 and options.recompute_advantages:
            targets = [
                recomputed_targets(policy, p, model.gamma, model.gae_lambda, bootstraps[i], device)
                for i, p in enumerate(parts)
            ]
            bootstraps = [t[2] for t in targets]
            rows.set_targets([t[0] for t in targets], [t[1] for t in targets])
        losses.approx_kl = []
        if options.minibatch_sampling == "stratified":
            batches = stratified_minibatches(rows.tasks_np, model.batch_size, n_tasks)
        else:
            batches = mixed_minibatches(len(rows), model.batch_size)
        for batch in batches:
            policy_loss, v_loss, entropy_loss, log_prob, old_log_prob = _minibatch_loss(
                model, rows, batch, options, clip_range, clip_range_vf
            )
            losses.policy_gradient.append(policy_loss.item())
            losses.clip_fractions.append(th.mean((th.abs(th.exp(log_prob - old_log_prob) - 1) > clip_range).float()).item())
            losses.value.append(v_loss.item())
            losses.entropy.append(entropy_loss.item())
            losses.last = policy_loss + model.ent_coef * entropy_loss + model.vf_coef * v_loss
            with th.no_grad():
                log_ratio = log_prob - old_log_prob
                approx_kl_div = float(th.mean((th.exp(log_ratio) - 1) - log_ratio))
                losses.approx_kl.append(approx_kl_div)
            if model.target_kl is not None and approx_kl_div > 1.5 * model.target_kl:
                continue_training = False
                break
            policy.optimizer.zero_grad()
            losses.last.backward()
            th.nn.utils.clip_grad_norm_(policy.parameters(), model.max_grad_norm)
            policy.optimizer.step()
        model._n_updates += 1
        if not continue_training:
            break
    _log(model, losses, rows, clip_range, clip_range_vf)


def _log(model: PPO, losses: _Losses, rows: _Rows, clip_range: float, clip_range_vf: float | None) -> None:
    """``PPO.train``'s ``train/`` entries."""
    logger = model.logger
    logger.record("train/entropy_loss", np.mean(losses.entropy))
    logger.record("train/policy_gradient_loss", np.mean(losses.policy_gradient))
    logger.record("train/value_loss", np.mean(losses.value))
    logger.record("train/approx_kl", np.mean(losses.approx_kl))
    logger.record("train/clip_fraction", np.mean(losses.clip_fractions))
    logger.record("train/loss", losses.last.item())
    logger.record("train/explained_variance", explained_variance(rows.values_np, rows.returns_np))
    try:
        logger.record("train/std", th.exp(model.policy.log_std).mean().item())
    except AttributeError:
        pass  # no Gaussian head for the active task
    logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
    logger.record("train/clip_range", clip_range)
    if clip_range_vf is not None:
        logger.record("train/clip_range_vf", clip_range_vf)
