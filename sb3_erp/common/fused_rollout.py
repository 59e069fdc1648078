"""SB3's ``collect_rollouts`` with the policy's forward pass in numpy (see ``fused_update``).

On the paper's modules a rollout step of SB3 spends most of its time outside physics: a torch
forward of actor and critic with ``torch.distributions`` objects, tensor conversions, per-env
critic calls for truncated episodes and ``RolloutBuffer.add``'s copies. :class:`FusedRollout`
does the same steps in the same order, with the same callbacks and the same random draws
(Gaussian noise from torch's generator, as ``Normal.rsample``; categorical draws by torch's
``Categorical`` for Discrete tasks), computing the actor and critic
in one stacked numpy forward and the truncation values of all finished envs in one call. Results
agree with SB3's path to float32 rounding (``tests/test_fused_update.py``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_erp.common.callbacks import locals_updater
from sb3_erp.common.fused_update import FusedPPOUpdate, dense_forward
from sb3_erp.common.vec_env import clip_ufunc

if TYPE_CHECKING:
    from sb3_erp.mt_ppo.mt_ppo import MultiTaskPPO

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # as torch's Normal.log_prob computes it


class FusedRollout:
    """Fills a rollout buffer as ``OnPolicyAlgorithm.collect_rollouts`` does, with a numpy forward.

    :param layouts: where the stacked networks' index maps come from (shared with the update).
    """

    def __init__(self, layouts: FusedPPOUpdate) -> None:
        self.layouts = layouts
        self._cache: dict[int, tuple[tuple[int, ...], list[np.ndarray], list[np.ndarray]]] = {}

    def _network(self, model: MultiTaskPPO) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The active task's stacked weights, rebuilt whenever a parameter has changed."""
        policy = model.policy
        layout = self.layouts.layout(policy, policy.active_task)
        key = tuple(p._version for p in layout.params)
        cached = self._cache.get(layout.task)
        if cached is None or cached[0] != key:
            cached = self._cache[layout.task] = (key, *layout.dense(layout.gather(list(layout.params))))
        return cached[1], cached[2]

    def collect(
        self, model: MultiTaskPPO, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """``collect_rollouts`` of ``model``: ``n_rollout_steps`` steps of ``env`` into ``rollout_buffer``.

        :param model: the algorithm (its policy passes ``unsupported_reason``).
        :param env: the active task's env.
        :param callback: the callbacks, called as SB3 calls them.
        :param rollout_buffer: the active task's buffer.
        :param n_rollout_steps: steps per env.
        :return: ``False`` if a callback stopped the rollout.
        """
        assert model._last_obs is not None, "No previous observation was provided"
        policy = model.policy
        policy.set_training_mode(False)
        weights, biases = self._network(model)
        n_envs, gamma = env.num_envs, model.gamma
        discrete = isinstance(model.action_space, spaces.Discrete)
        if not discrete:
            with th.no_grad():
                scale_t = policy.log_std.exp()
                log_scale = scale_t.log().numpy()
            scale = scale_t.numpy()
            two_var = 2 * (scale * scale)
            low, high = model.action_space.low, model.action_space.high  # type: ignore[union-attr]
            # Drawn in place at every step: the same draws as Normal.rsample's fresh tensor of this shape.
            noise_tensor = th.empty((n_envs, scale.shape[0]))
            noise = noise_tensor.numpy()
        n_steps = 0
        rollout_buffer.reset()
        callback.on_rollout_start()
        new_obs = dones = None
        # What callbacks see as ``self.locals``: SB3's collect_rollouts variables, by SB3's names
        # (this function's own helpers would only make every callback's dict.update longer).
        update_locals = locals_updater(callback)
        step_locals: dict[str, Any] = {
            "self": model,
            "env": env,
            "callback": callback,
            "rollout_buffer": rollout_buffer,
            "n_rollout_steps": n_rollout_steps,
        }
        while n_steps < n_rollout_steps:
            obs = np.asarray(model._last_obs, dtype=np.float32)
            out = dense_forward(weights, biases, obs)
            if discrete:
                # Categorical(logits).sample() and .log_prob(): normalised logits and their softmax
                # (here in numpy, equal to torch's to float32 rounding), then torch's multinomial
                # draw per env from the same generator, as SB3's CategoricalDistribution makes it.
                shifted = out[0] - out[0].max(axis=1, keepdims=True)
                log_p = shifted - np.log(np.add.reduce(np.exp(shifted), axis=1, keepdims=True))
                sample = th.multinomial(th.from_numpy(np.exp(log_p)), 1, True)[:, 0].numpy()
                log_prob = log_p[np.arange(n_envs), sample]
                actions = clipped_actions = sample
            else:
                mean = out[0]
                noise_tensor.normal_()
                actions = mean + noise * scale
                diff = actions - mean
                log_prob = np.add.reduce(-(diff * diff) / two_var - log_scale - _LOG_SQRT_2PI, axis=1)
                clipped_actions = clip_ufunc(actions, low, high)
            value = out[1, :, :1]
            new_obs, rewards, dones, infos = env.step(clipped_actions)
            model.num_timesteps += n_envs
            step_locals.update(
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
            update_locals(step_locals)
            if not callback.on_step():
                return False
            model._update_info_buffer(infos, dones)
            n_steps += 1
            truncated = [
                i
                for i in dones.nonzero()[0]
                if infos[i].get("terminal_observation") is not None and infos[i].get("TimeLimit.truncated", False)
            ]
            if truncated:
                # Bootstrap truncated episodes with the value of their last observation (SB3 #633).
                terminal = np.stack([infos[i]["terminal_observation"] for i in truncated]).astype(np.float32)
                rewards[truncated] += gamma * dense_forward(weights, biases, terminal)[1, :, 0]
            stored = actions.reshape(-1, 1) if discrete else actions  # as SB3 stores Discrete actions
            self._add(rollout_buffer, model._last_obs, stored, rewards, model._last_episode_starts, value, log_prob)
            model._last_obs = new_obs  # type: ignore[assignment]
            model._last_episode_starts = dones
        last = dense_forward(weights, biases, np.asarray(new_obs, dtype=np.float32))[1, :, :1]
        values = th.from_numpy(last)
        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)  # type: ignore[arg-type]
        step_locals.update(n_steps=n_steps, values=values)
        update_locals(step_locals)
        callback.on_rollout_end()
        return True

    @staticmethod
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
