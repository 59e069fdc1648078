"""MTPPO's fused numpy update against SB3's PPO.train on the same joint buffers."""

import numpy as np
import pytest

from sb3_erp import MTPPO
from sb3_erp.envs import make_reacher_tasks, make_task_vec_env
from tests.test_mt_ppo import StopAfter


def _mtppo(fused, batch_size, **kwargs):
    # Two Gaussian heads (2- and 3-DoF arms) and a categorical one (CartPole), mixed in minibatches.
    envs = [*make_reacher_tasks(n_envs=2, seed=0, dofs=(2, 3)), make_task_vec_env("CartPole-v1", 2, seed=5)]
    model = MTPPO(
        "SharedMlpPolicy", envs, n_steps=32, batch_size=batch_size, n_epochs=3, seed=0, fused=fused, ent_coef=0.01, **kwargs
    )
    model.learn(10**9, callback=[StopAfter(3)])  # trained before the next model is built: same global draws
    return model


def _adam_steps(model):
    return [float(model.policy.optimizer.state[p]["step"]) for p in model.policy.parameters() if p.numel()]


@pytest.mark.parametrize("batch_size", [64, 8])
def test_fused_shared_update_matches_sb3(batch_size):
    """Same parameters, Adam moments and step counts as PPO.train after three iterations; with
    minibatches of 8 some hold no sample of a head, which then must neither move nor count a step."""
    fused, sb3 = _mtppo(True, batch_size), _mtppo(False, batch_size)
    assert fused.uses_fused_path and not sb3.uses_fused_path
    for (name, a), b in zip(fused.policy.named_parameters(), sb3.policy.parameters()):
        np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), atol=2e-6, err_msg=name)
        if a.numel():
            sa, sb = fused.policy.optimizer.state[a], sb3.policy.optimizer.state[b]
            assert float(sa["step"]) == float(sb["step"]), name
            np.testing.assert_allclose(sa["exp_avg"].numpy(), sb["exp_avg"].numpy(), atol=1e-5, err_msg=name)
            np.testing.assert_allclose(sa["exp_avg_sq"].numpy(), sb["exp_avg_sq"].numpy(), atol=1e-6, err_msg=name)
    steps = _adam_steps(fused)
    if batch_size == 8:
        assert len(set(steps)) > 1  # some head sat out some minibatches
    else:
        assert len(set(steps)) == 1
    for a, b in zip(fused.history, sb3.history):  # the same episodes, to float32 rounding of the actions
        np.testing.assert_allclose(np.array(a["return"], dtype=float), np.array(b["return"], dtype=float), rtol=1e-5)
    for key in ("train/value_loss", "train/policy_gradient_loss", "train/entropy_loss", "train/approx_kl"):
        assert fused.logger.name_to_value.get(key, 0.0) == pytest.approx(sb3.logger.name_to_value.get(key, 0.0), rel=1e-3)


def test_fused_shared_falls_back_and_says_why():
    model = _mtppo(True, 64, clip_range_vf=0.2)
    assert not model.uses_fused_path
    assert "clip_range_vf" in model.backend.reason
