"""SB3's ``collect_rollouts`` with the policy's forward pass in numpy (see ``fused_update``).

On the paper's modules a rollout step of SB3 spends most of its time outside physics: a torch
forward of actor and critic with ``torch.distributions`` objects, tensor conversions, per-env
critic calls for truncated episodes and ``RolloutBuffer.add``'s copies. :class:`FusedRollout`
does the same steps in the same order, with the same callbacks and the same random draws
(Gaussian noise from torch's generator, as ``Normal.rsample``; categorical draws by torch's
``Categorical`` for Discrete tasks), computing the actor and critic
in one stacked numpy forward and the truncation values of all finished envs in one call. Results
agree with SB3's path to float32 rounding (``tests/test_fused_update.py``).

:meth:`FusedRollout.collect_lockstep` runs the evaluation rollouts of several tasks side by side:
one forward of the shared hidden layers per step for all their envs, then each task's head, its
draws, its env step and the callbacks. The hidden layers of every task are the same function (all
modules see the task's observation; only the heads differ), so this is the sequential evaluation
with one large product per layer instead of one small product per task.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_erp.common.multitask.callbacks import locals_updater
from sb3_erp.common.multitask.vec_env import clip_ufunc
from sb3_erp.common.policies.shared_policy import SharedMlpPolicy
from sb3_erp.mt_ppo.fused import shared_update
from sb3_erp.mt_ppo.fused.kernels import dense_forward, head_forward, hidden_forward, take
from sb3_erp.mt_ppo.fused.update import FusedPPOUpdate
from sb3_erp.mt_ppo.task_state import StepRecorder

if TYPE_CHECKING:
    # The algorithm these serve (MultiTaskPPO, an SB3 PPO), named by SB3's class: the fused
    # path does not import the algorithm that owns it.
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import BasePolicy

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # as torch's Normal.log_prob computes it


def _categorical(logits: np.ndarray, n_envs: int) -> tuple[np.ndarray, np.ndarray]:
    """Categorical(logits).sample() and .log_prob(): normalised logits and their softmax (in
    numpy, equal to torch's to float32 rounding), then torch's multinomial draw per env from the
    same generator, as SB3's CategoricalDistribution makes it."""
    shifted = logits - logits.max(axis=1, keepdims=True)
    log_p = shifted - np.log(np.add.reduce(np.exp(shifted), axis=1, keepdims=True))
    sample = th.multinomial(th.from_numpy(np.exp(log_p)), 1, True)[:, 0].numpy()
    return sample, log_p[np.arange(n_envs), sample]


def _gaussian(
    mean: np.ndarray,
    noise: np.ndarray,
    scale: np.ndarray,
    two_var: np.ndarray,
    log_scale: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normal(mean, scale).rsample() from the step's standard noise, its log-prob (as torch's
    Normal.log_prob sums it) and the actions clipped to the space."""
    actions = mean + noise * scale
    diff = actions - mean
    log_prob = np.add.reduce(-(diff * diff) / two_var - log_scale - _LOG_SQRT_2PI, axis=1)
    return actions, log_prob, clip_ufunc(actions, low, high)


def _step_locals(locals_: dict[str, Any], n_steps: int, obs: np.ndarray, actions: Any, value: np.ndarray,
                 log_prob: np.ndarray, clipped_actions: Any, new_obs: Any, rewards: np.ndarray, dones: np.ndarray,
                 infos: list[dict[str, Any]]) -> None:  # fmt: skip
    """A step's variables by SB3's ``collect_rollouts`` names, into what callbacks see as ``locals``."""
    locals_.update(
        n_steps=n_steps,
        obs_tensor=th.from_numpy(obs),
        actions=actions,
        values=th.from_numpy(value),
        log_probs=th.from_numpy(log_prob),
        clipped_actions=clipped_actions,
        new_obs=new_obs,
        rewards=rewards,
        dones=dones,
        infos=infos,
    )


def _bootstrap_truncated(
    rewards: np.ndarray,
    dones: np.ndarray,
    infos: list[dict[str, Any]],
    weights: list[np.ndarray],
    biases: list[np.ndarray],
    gamma: float,
) -> None:
    """Add to truncated episodes' last rewards the discounted value of their last observation
    (SB3 #633), all of a step's truncated envs in one forward."""
    truncated = [
        i
        for i in dones.nonzero()[0]
        if infos[i].get("terminal_observation") is not None and infos[i].get("TimeLimit.truncated", False)
    ]
    if truncated:
        terminal = np.stack([infos[i]["terminal_observation"] for i in truncated]).astype(np.float32)
        rewards[truncated] += gamma * dense_forward(weights, biases, terminal)[1, :, 0]


class TaskStream(Protocol):
    """One task's rollout state as the fused rollouts read and advance it (a
    :class:`~sb3_erp.mt_ppo.task_state.TaskSlot`): what a rollout advances is there at every
    step, as in SB3's own.

    ``env``: the task's env; ``rollout_buffer``: its buffer, filled by the rollout; ``last_obs``:
    the observations the next step acts on (SB3's ``_last_obs``); ``last_episode_starts``: whether
    each env's last step began an episode.
    """

    env: VecEnv
    rollout_buffer: RolloutBuffer
    last_obs: Any
    last_episode_starts: Any


@dataclass
class _Head:
    """A task's action head during a rollout: its distribution's constants and, for the side-by-side
    evaluation, its standard-noise draws made up front."""

    discrete: bool
    n_envs: int
    scale: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    two_var: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    log_scale: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    low: Any = None
    high: Any = None
    noise: list[np.ndarray] = field(default_factory=list)

    @classmethod
    def of(cls, env: VecEnv, log_std: th.Tensor | None) -> _Head:
        """The head for ``env``'s action space, Gaussian with ``log_std`` (``None``: categorical)."""
        if log_std is None:
            return cls(discrete=True, n_envs=env.num_envs)
        with th.no_grad():
            scale_t = log_std.exp()
            log_scale = scale_t.log().numpy()
        scale = scale_t.numpy()
        space = env.action_space
        return cls(False, env.num_envs, scale, 2 * (scale * scale), log_scale, space.low, space.high)  # type: ignore[attr-defined]

    def draw_noise(self, steps: int) -> None:
        """``steps`` standard-normal draws of the shape :meth:`FusedRollout.collect` draws, in its order."""
        if self.discrete:
            return
        noise_tensor = th.empty((self.n_envs, self.scale.shape[0]))
        for _ in range(steps):
            noise_tensor.normal_()
            self.noise.append(noise_tensor.numpy().copy())


class _Step:
    """One env step of one task from its network's output, as ``collect_rollouts``' loop body
    makes it: the draws, the env step, the callbacks, the task's episodes, the truncation
    bootstrap and the buffer row."""

    def __init__(
        self,
        algorithm: PPO,
        callback: BaseCallback,
        update_locals: Callable[[dict[str, Any]], None],
        step_locals: dict[str, Any],
    ) -> None:
        self.algorithm, self.callback, self.update_locals, self.step_locals = algorithm, callback, update_locals, step_locals
        self.gamma = algorithm.gamma

    def __call__(
        self,
        stream: TaskStream,
        record: StepRecorder,
        head: _Head,
        n_steps: int,
        obs: np.ndarray,
        out: np.ndarray,
        noise: np.ndarray | None,
        weights: list[np.ndarray],
        biases: list[np.ndarray],
    ) -> bool:
        """:return: ``False`` if a callback stopped the rollout."""
        if head.discrete:
            actions, log_prob = _categorical(out[0], head.n_envs)
            clipped_actions = actions
        else:
            actions, log_prob, clipped_actions = _gaussian(
                out[0], noise, head.scale, head.two_var, head.log_scale, head.low, head.high
            )
        value = out[1, :, :1]
        new_obs, rewards, dones, infos = stream.env.step(clipped_actions)
        self.algorithm.num_timesteps += head.n_envs
        _step_locals(self.step_locals, n_steps, obs, actions, value, log_prob, clipped_actions, new_obs, rewards, dones, infos)
        self.update_locals(self.step_locals)
        if not self.callback.on_step():
            return False
        record(infos, dones)
        _bootstrap_truncated(rewards, dones, infos, weights, biases, self.gamma)
        stored = actions.reshape(-1, 1) if head.discrete else actions  # as SB3 stores Discrete actions
        _add(stream.rollout_buffer, stream.last_obs, stored, rewards, stream.last_episode_starts, value, log_prob)
        stream.last_obs, stream.last_episode_starts = new_obs, dones
        return True


class FusedRollout:
    """Fills a rollout buffer as ``OnPolicyAlgorithm.collect_rollouts`` does, with a numpy forward.

    :param layouts: where the stacked networks' index maps come from (shared with the update).
    """

    def __init__(self, layouts: FusedPPOUpdate) -> None:
        self.layouts = layouts
        self._key: tuple[int, ...] | None = None
        self._values: np.ndarray | None = None
        # Hidden layers by task (task-first layouts, one kept) or under None (canonical: shared).
        self._hidden: dict[int | None, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        self._heads: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _network(self, policy: BasePolicy, task: int, canonical: bool) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """``task``'s stacked weights and biases (hidden layers, then its head), rebuilt whenever a
        parameter has changed; the hidden layers are shared by every task with canonical layouts."""
        if isinstance(policy, SharedMlpPolicy):
            return self._shared_network(policy, task)
        layout = self.layouts.layout(policy, task, canonical)  # type: ignore[arg-type]
        key = tuple(p._version for p in layout.params)
        if key != self._key or self._values is None:
            self._key, self._hidden, self._heads = key, {}, {}
            self._values = layout.gather(list(layout.params))
        values = self._values
        which = None if layout.canonical else task
        hidden = self._hidden.get(which)
        if hidden is None:
            if which is not None:
                self._hidden.clear()  # rebuilt at the next parameter change anyway: keep one
            hidden = self._hidden[which] = (
                [take(values, w) for w in layout.weights[:-1]],
                [values[b].sum(axis=2) for b in layout.biases[:-1]],
            )
        head = self._heads.get(task)
        if head is None:
            head = self._heads[task] = (take(values, layout.weights[-1]), values[layout.biases[-1]].sum(axis=2))
        return [*hidden[0], head[0]], [*hidden[1], head[1]]

    def _shared_network(self, policy: SharedMlpPolicy, task: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """A ``SharedMlpPolicy``'s network for ``task``: the shared hidden layers, its head."""
        key = tuple(p._version for p in policy.parameters())
        if key != self._key:
            self._key, self._hidden, self._heads, self._values = key, {}, {}, None
        hidden = self._hidden.get(None)
        if hidden is None:
            hidden = self._hidden[None] = shared_update.stacked_hidden(policy)
        head = self._heads.get(task)
        if head is None:
            head = self._heads[task] = shared_update.stacked_head(policy, task)
        return [*hidden[0], head[0]], [*hidden[1], head[1]]

    def collect(
        self,
        algorithm: PPO,
        stream: TaskStream,
        record: StepRecorder,
        callback: BaseCallback,
        n_rollout_steps: int,
        canonical: bool = False,
    ) -> bool:
        """``collect_rollouts``: ``n_rollout_steps`` steps of ``stream``'s env into its buffer, with
        ``algorithm``'s policy on its active task.

        :param algorithm: what callbacks see as ``self`` (its ``num_timesteps`` counts the steps;
            its ``policy`` passes ``unsupported_reason``; its ``gamma`` bootstraps truncations).
        :param stream: the active task's env, buffer and last observations (advanced in place).
        :param record: records each step's finished episodes (after the callbacks, as SB3's ``_update_info_buffer``).
        :param callback: the callbacks, called as SB3 calls them.
        :param n_rollout_steps: steps per env.
        :param canonical: the layouts shared by every task (``batched_evaluation``).
        :return: ``False`` if a callback stopped the rollout.
        """
        assert stream.last_obs is not None, "No previous observation was provided"
        policy = algorithm.policy
        policy.set_training_mode(False)
        weights, biases = self._network(policy, policy.active_task, canonical)
        env, rollout_buffer = stream.env, stream.rollout_buffer
        head = _Head.of(env, None if isinstance(env.action_space, spaces.Discrete) else policy.log_std)
        if not head.discrete:
            # Drawn in place at every step: the same draws as Normal.rsample's fresh tensor of this shape.
            noise_tensor = th.empty((head.n_envs, head.scale.shape[0]))
            noise = noise_tensor.numpy()
        n_steps = 0
        rollout_buffer.reset()
        callback.on_rollout_start()
        new_obs = dones = None
        # What callbacks see as ``self.locals``: SB3's collect_rollouts variables, by SB3's names
        # (this function's own helpers would only make every callback's dict.update longer).
        update_locals = locals_updater(callback)
        step_locals: dict[str, Any] = {
            "self": algorithm,
            "env": env,
            "callback": callback,
            "rollout_buffer": rollout_buffer,
            "n_rollout_steps": n_rollout_steps,
        }
        step = _Step(algorithm, callback, update_locals, step_locals)
        while n_steps < n_rollout_steps:
            obs = np.asarray(stream.last_obs, dtype=np.float32)
            out = dense_forward(weights, biases, obs)
            if not head.discrete:
                noise_tensor.normal_()
            if not step(stream, record, head, n_steps, obs, out, None if head.discrete else noise, weights, biases):
                return False
            n_steps += 1
        new_obs, dones = stream.last_obs, stream.last_episode_starts
        last = dense_forward(weights, biases, np.asarray(new_obs, dtype=np.float32))[1, :, :1]
        values = th.from_numpy(last)
        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)  # type: ignore[arg-type]
        step_locals.update(n_steps=n_steps, values=values)
        update_locals(step_locals)
        callback.on_rollout_end()
        return True

    def collect_lockstep(
        self,
        algorithm: PPO,
        tasks: list[int],
        streams: list[TaskStream],
        records: list[StepRecorder],
        callback: BaseCallback,
        n_rollout_steps: int,
        rollouts: int = 1,
    ) -> bool:
        """``rollouts`` rollouts of ``n_rollout_steps`` of each of ``tasks`` (not the active one), in
        lockstep: each step one forward of the hidden layers over every task's envs, then per task
        (in order) its head, its draws, its env step, the callbacks' ``on_step`` with that task's
        locals (``env``, ``rollout_buffer``, ...) and its buffer, as :meth:`collect` would.

        Each task's Gaussian noise is drawn up front, task after task, with the calls
        :meth:`collect` makes, so the draws are those of evaluating the tasks one after the other
        (categorical draws depend on the step's probabilities and are made at the step).
        ``on_rollout_start`` and ``on_rollout_end`` are called once per round, for all tasks.

        :param algorithm: what callbacks see as ``self``, its policy with canonical layouts.
        :param tasks: the tasks to run.
        :param streams: each task's env, buffer and last observations (advanced in place).
        :param records: each task's recorder of its finished episodes.
        :param callback: the callbacks.
        :param n_rollout_steps: steps per env and rollout.
        :param rollouts: rounds of ``n_rollout_steps``.
        :return: ``False`` if a callback stopped.
        """
        policy = algorithm.policy
        policy.set_training_mode(False)
        networks = [self._network(policy, t, True) for t in tasks]
        hidden_w, hidden_b = networks[0][0][:-1], networks[0][1][:-1]
        heads = [
            _Head.of(stream.env, None if isinstance(stream.env.action_space, spaces.Discrete) else policy.log_stds[task])
            for task, stream in zip(tasks, streams)
        ]
        for head in heads:  # task after task, as sequential evaluations would draw them
            head.draw_noise(rollouts * n_rollout_steps)
        rows = np.cumsum([0] + [h.n_envs for h in heads])
        update_locals = locals_updater(callback)
        for round_ in range(rollouts):
            for stream in streams:
                stream.rollout_buffer.reset()
            callback.on_rollout_start()
            step_locals: dict[str, Any] = {"self": algorithm, "callback": callback, "n_rollout_steps": n_rollout_steps}
            step = _Step(algorithm, callback, update_locals, step_locals)
            for n_steps in range(n_rollout_steps):
                obs = np.concatenate([np.asarray(stream.last_obs, dtype=np.float32) for stream in streams])
                features = hidden_forward(hidden_w, hidden_b, obs)
                for i, (stream, record, head, (weights, biases)) in enumerate(zip(streams, records, heads, networks)):
                    out = head_forward(features[:, rows[i] : rows[i + 1]], weights[-1], biases[-1])
                    noise = None if head.discrete else head.noise[round_ * n_rollout_steps + n_steps]
                    step_locals.update(env=stream.env, rollout_buffer=stream.rollout_buffer)
                    if not step(stream, record, head, n_steps, obs[rows[i] : rows[i + 1]], out, noise, weights, biases):
                        return False
            last = np.concatenate([np.asarray(stream.last_obs, dtype=np.float32) for stream in streams])
            features = hidden_forward(hidden_w, hidden_b, last)
            for i, (stream, (weights, biases)) in enumerate(zip(streams, networks)):
                out = head_forward(features[:, rows[i] : rows[i + 1]], weights[-1], biases[-1])
                values = th.from_numpy(out[1, :, :1])
                stream.rollout_buffer.compute_returns_and_advantage(last_values=values, dones=stream.last_episode_starts)  # type: ignore[arg-type]
            callback.on_rollout_end()
        return True


def _add(buffer: RolloutBuffer, obs: Any, action: Any, reward: Any, start: Any, value: Any, log_prob: Any) -> None:
    """``RolloutBuffer.add`` for flat Box spaces, without its tensor round trips."""
    pos = buffer.pos
    buffer.observations[pos] = obs
    buffer.actions[pos] = action
    buffer.rewards[pos] = reward
    buffer.episode_starts[pos] = start
    buffer.values[pos] = value[:, 0]
    buffer.log_probs[pos] = log_prob
    buffer.pos += 1
    if buffer.pos == buffer.buffer_size:
        buffer.full = True
