"""Batched evaluation: the other tasks side by side, one forward per step, against one after the other."""

import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from sb3_erp import ERPCallback, MultiTaskPPO
from sb3_erp.envs import make_reacher_tasks
from tests.test_fused_update import _compare, _model
from tests.test_mt_ppo import StopAfter


class _StepsPerEnv(BaseCallback):
    """Counts the on_step calls made with each env in the locals, and the timesteps they saw."""

    def __init__(self):
        super().__init__()
        self.steps: dict[int, int] = {}
        self.timesteps: list[int] = []

    def _on_step(self):
        env = id(self.locals["env"])
        self.steps[env] = self.steps.get(env, 0) + 1
        assert len(self.locals["actions"]) == self.locals["env"].num_envs
        self.timesteps.append(self.model.num_timesteps)
        return True


def _run(batched, policy="BPNNPolicy", iterations=8, eval_rollouts=1, callback=None):
    model = MultiTaskPPO(
        policy,
        make_reacher_tasks(n_envs=3, seed=7),
        jumpstart_iterations=1,
        n_steps=50,
        batch_size=50,
        n_epochs=2,
        seed=7,
        eval_rollouts=eval_rollouts,
        batched_evaluation=batched,
        policy_kwargs=dict(net_arch=[8, 8]),
    )
    return model.learn(10**9, callback=[ERPCallback(), StopAfter(iterations), *([callback] if callback else [])])


@pytest.mark.parametrize("eval_rollouts", [1, 2])
def test_batched_evaluation_is_the_sequential_one(eval_rollouts):
    """Same draws, envs and budget: the same run to float32 rounding (task choices included)."""
    batched, sequential = (_run(b, eval_rollouts=eval_rollouts) for b in (True, False))
    assert batched._batches_evaluation() and not sequential._batches_evaluation()
    assert [r["task"] for r in batched.history] == [r["task"] for r in sequential.history]
    assert sum(r["phase"] == "main" for r in batched.history) >= 4
    assert batched.num_timesteps == sequential.num_timesteps
    assert batched.num_episodes == sequential.num_episodes
    for a, b in zip(batched.history, sequential.history):
        for key in ("return", "return_norm", "distance", "path_deviation"):
            np.testing.assert_allclose(np.array(a[key], float), np.array(b[key], float), rtol=1e-4, atol=1e-4, err_msg=key)
    # The parameters (the policy's selected task is where the last rollout left it: not compared).
    for (name, a), b in zip(batched.policy.named_parameters(), sequential.policy.parameters()):
        np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), rtol=0, atol=1e-4, err_msg=name)
    for k in range(batched.n_tasks):
        a, b = batched.task_state(k), sequential.task_state(k)
        np.testing.assert_allclose(batched.task_envs[k].obs_rms.mean, sequential.task_envs[k].obs_rms.mean, atol=1e-5)
        assert len(a.ep_info_buffer) == len(b.ep_info_buffer)
        np.testing.assert_allclose(
            [e["r"] for e in a.ep_info_buffer], [e["r"] for e in b.ep_info_buffer], rtol=1e-4, atol=1e-4
        )
        np.testing.assert_allclose(a.rollout_buffer.returns, b.rollout_buffer.returns, rtol=1e-3, atol=1e-3)


def test_batched_evaluation_calls_back_every_task_step_with_its_locals():
    counter = _StepsPerEnv()
    model = _run(True, iterations=4, callback=counter)
    mains = sum(r["phase"] == "main" for r in model.history)
    assert mains >= 1
    # Every task: its jumpstart rollout, then per main iteration one rollout (trained or evaluated).
    for env in model.task_envs:
        assert counter.steps[id(env)] == 50 * (1 + mains)
    assert counter.timesteps == sorted(counter.timesteps)
    assert model.num_timesteps == counter.timesteps[-1]


def test_independent_modules_are_evaluated_one_after_the_other():
    """Nothing to share without laterals: the option changes nothing, bit for bit."""
    batched, sequential = (_run(b, policy="IndependentMlpPolicy", iterations=5) for b in (True, False))
    assert not batched._batches_evaluation()
    assert [r["return"] for r in batched.history] == [r["return"] for r in sequential.history]


def test_canonical_layout_update_equals_autograd():
    """With batched evaluation the modules stack in task order: the fused update is still SB3's."""
    model = _model("BPNNPolicy")
    model.batched_evaluation = True
    moved = _compare(model, 1, False)
    assert "actor.task_modules.1.layer1_weight" in moved


def test_a_callback_stopping_mid_evaluation_ends_the_run():
    class StopAt(BaseCallback):
        def _on_step(self):
            return self.model.num_timesteps < 699

    model = _run(True, iterations=50, callback=StopAt())
    assert model.num_timesteps == 699  # stopped at the step that said so, mid-evaluation
    assert model.history[-1]["timesteps"] < 699  # the interrupted iteration is not recorded
