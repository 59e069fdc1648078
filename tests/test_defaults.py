"""MultiTaskPPO's defaults are SB3's; the paper's reacher settings are PAPER_HYPERPARAMS."""

import inspect

import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_erp import MTPPO, PAPER_HYPERPARAMS, MultiTaskPPO
from sb3_erp.experiments.config import DEFAULT_CONFIG, TrainConfig, load_config, policy_kwargs
from sb3_erp.experiments.run import model_kwargs
from sb3_erp.mt_ppo import algorithm_for

TASKS = ["CartPole-v1", "Acrobot-v1"]  # observations 4 and 6 (padded onto 6), Discrete(2) and Discrete(3)
PPO_DEFAULTS = ("learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "ent_coef", "vf_coef")


def _sb3_ppo_defaults():
    parameters = inspect.signature(PPO.__init__).parameters
    return {name: parameters[name].default for name in (*PPO_DEFAULTS, "clip_range", "max_grad_norm")}


def _count(module):
    return sum(p.numel() for p in module.parameters())


def _sb3_policy_size(n_inputs, n_actions):
    """The parameters of SB3's default MlpPolicy (PPO("MlpPolicy", env)) for one task."""
    observation = spaces.Box(-np.inf, np.inf, (n_inputs,), dtype=np.float32)
    return _count(ActorCriticPolicy(observation, spaces.Discrete(n_actions), lambda _: 3e-4))


@pytest.mark.parametrize("policy", ["BPNNPolicy", "IndependentMlpPolicy", "SharedMlpPolicy"])
def test_defaults_are_sb3_ppo(policy):
    model = algorithm_for(policy)(policy, TASKS)
    sb3 = _sb3_ppo_defaults()
    for name in PPO_DEFAULTS:
        assert getattr(model, name) == sb3[name], name
    assert model.clip_range(1.0) == sb3["clip_range"] and model.max_grad_norm == sb3["max_grad_norm"]
    assert [env.num_envs for env in model.task_envs] == [1, 1]  # as PPO("MlpPolicy", "CartPole-v1")
    assert model.normalize and model.jumpstart_iterations == (0 if policy == "SharedMlpPolicy" else 20)


def test_independent_modules_are_sb3_default_mlps():
    """Each task's module is SB3's default MlpPolicy of the padded input (6) and its actions."""
    model = MultiTaskPPO("IndependentMlpPolicy", TASKS)
    assert _count(model.policy) == _sb3_policy_size(6, 2) + _sb3_policy_size(6, 3)  # 9,027 + 9,092
    bpnn = MultiTaskPPO("BPNNPolicy", TASKS)
    assert _count(bpnn.policy) > _count(model.policy)  # the same modules, and laterals
    shared = MTPPO("SharedMlpPolicy", TASKS)
    # One [64, 64] network on the input and a one-hot task id, one head per action space.
    assert _count(shared.policy) == _sb3_policy_size(8, 2) + (64 * 3 + 3)


def test_paper_hyperparams_give_the_paper_modules():
    from sb3_erp.envs import make_reacher_tasks

    model = MultiTaskPPO("IndependentMlpPolicy", make_reacher_tasks(n_envs=8, seed=0), **PAPER_HYPERPARAMS)
    assert model.gamma == 0.9 and model.n_steps == 100 and model.batch_size == 32
    # Three modules of [2, 2, 2] tanh actors and critics on 16 inputs, heads of 2, 3 and 4 actions.
    actor = sum(16 * 2 + 2 + 2 * 2 + 2 + 2 * 2 + 2 + 2 * n + n + n for n in (2, 3, 4))  # with log-std
    critic = 3 * (16 * 2 + 2 + 2 * 2 + 2 + 2 * 2 + 2 + 2 + 1)
    assert _count(model.policy) == actor + critic


def test_paper_hyperparams_are_reacher_yml():
    config = load_config(DEFAULT_CONFIG, "erp-bpnn")
    kwargs = model_kwargs(config)
    for key, value in PAPER_HYPERPARAMS.items():
        if key == "policy_kwargs":
            assert {k: list(v) if isinstance(v, tuple) else v for k, v in value.items()} == policy_kwargs(config)
        else:
            assert kwargs[key] == value, key
    assert config.n_envs == 8 and config.n_episodes == 100_000


def test_config_defaults_are_multitask_ppo_defaults():
    """A key a config leaves out takes MultiTaskPPO's default (rl-zoo3 leaves SB3's)."""
    parameters = inspect.signature(MultiTaskPPO.__init__).parameters
    config = TrainConfig()
    kwargs = model_kwargs(config)
    for key, value in kwargs.items():
        if key in ("policy_kwargs", "seed"):
            continue
        default = parameters[key].default
        if key == "jumpstart_iterations":  # None: 20 for per-task modules (BPNNPolicy, the config's), 0 for MTPPO
            default = 20
        assert default == value, key
    assert config.n_envs == parameters["n_envs"].default
    assert kwargs["policy_kwargs"] == {}


def test_the_configs_model_keys_are_multitaskppos_arguments_with_its_defaults():
    """Each option is declared once: a config key passed to MultiTaskPPO is one of its arguments,
    and leaving it out gives MultiTaskPPO's default."""
    import dataclasses

    from sb3_erp.experiments.config import MODEL_KEYS

    parameters = inspect.signature(MultiTaskPPO.__init__).parameters
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    assert set(MODEL_KEYS) <= set(parameters)
    for key in MODEL_KEYS:
        expected = parameters[key].default
        if key == "jumpstart_iterations":  # None: 20, or 0 for SharedMlpPolicy (the config refuses 20 there)
            expected = 20
        elif key == "seed":  # a run is always seeded (CleanRL's strict seeding); the class, as SB3's, not
            assert defaults[key] == 0 and expected is None
            continue
        elif key == "policy_kwargs":  # None: the policy's defaults, as the config's "dict()"
            assert defaults[key] == "dict()" and expected is None
            continue
        assert defaults[key] == expected, key
    # What a config gives MultiTaskPPO is exactly its model keys (schedules and policy_kwargs parsed).
    assert set(model_kwargs(TrainConfig(n_episodes=1))) == set(MODEL_KEYS)
