"""Every learn() continues the model's schedule, as SB3's learn() continues its policy."""

import pytest
import torch as th

from sb3_erp import MTPPO, ERPCallback, MultiTaskPPO, StopTrainingOnEpisodes
from sb3_erp.envs import make_reacher_tasks

POLICIES = ["BPNNPolicy", "IndependentMlpPolicy", "SharedMlpPolicy"]
# 2 envs x 50 steps: a jumpstart iteration is 100 steps, a main-loop one 300 (the other two
# tasks evaluated), an MTPPO iteration 300 (every task's rollout).
SMALL = dict(n_steps=50, batch_size=50, n_epochs=1, policy_kwargs=dict(net_arch=[8, 8]))


def _model(policy, seed=0):
    if policy == "SharedMlpPolicy":
        return MTPPO(policy, make_reacher_tasks(n_envs=2, seed=seed), seed=seed, **SMALL)
    return MultiTaskPPO(policy, make_reacher_tasks(n_envs=2, seed=seed), jumpstart_iterations=1, seed=seed, **SMALL)


def _phases(model):
    return [r["phase"] for r in model.history]


@pytest.mark.parametrize("policy", POLICIES)
def test_second_learn_continues_the_schedule(policy):
    model = _model(policy)
    model.learn(900, callback=ERPCallback())
    first = list(model.history)
    laterals = getattr(model.policy, "laterals_frozen", False)
    model.learn(600, callback=ERPCallback())  # SB3's default reset_num_timesteps=True
    assert model.history[: len(first)] == first  # kept, and grown
    assert len(model.history) == len(first) + 2
    assert [r["iteration"] for r in model.history] == list(range(1, len(model.history) + 1))
    jumpstart = 0 if policy == "SharedMlpPolicy" else 3
    assert _phases(model) == ["jumpstart"] * jumpstart + ["main"] * (len(model.history) - jumpstart)
    assert getattr(model.policy, "laterals_frozen", False) is laterals is False
    # reset_num_timesteps restarts SB3's timestep counter, and nothing of the schedule.
    assert model.history[-1]["timesteps"] == 600 and model.num_timesteps == 600


@pytest.mark.parametrize("policy", POLICIES)
def test_two_learns_equal_one_of_the_summed_budget(policy):
    whole = _model(policy)
    whole.learn(1500, callback=ERPCallback())
    parts = _model(policy)
    parts.learn(900, callback=ERPCallback())
    parts.learn(600, callback=ERPCallback(), reset_num_timesteps=False)
    assert parts.history == whole.history
    for a, b in zip(parts.policy.parameters(), whole.policy.parameters()):
        assert th.equal(a, b)


@pytest.mark.parametrize("policy", POLICIES)
def test_load_with_envs_then_learn_continues(tmp_path, policy):
    whole = _model(policy)
    whole.learn(1500, callback=ERPCallback())
    first = _model(policy)
    first.learn(900, callback=ERPCallback())
    first.save(tmp_path / "model")
    loaded = type(first).load(tmp_path / "model.zip", envs=make_reacher_tasks(n_envs=2, seed=0), restore_envs=True)
    loaded.learn(600, callback=ERPCallback(), reset_num_timesteps=False)
    assert loaded.history == whole.history  # no second jumpstart, laterals not refrozen: exactly the same run
    # A default learn() on a loaded model continues too (its envs reset, as SB3 resets them).
    again = type(first).load(tmp_path / "model.zip", env=make_reacher_tasks(n_envs=2, seed=0))  # SB3's keyword
    again.learn(600, callback=ERPCallback())
    assert len(again.history) == len(first.history) + 2 and _phases(again)[-2:] == ["main", "main"]
    assert again.history[: len(first.history)] == first.history


def test_load_env_keyword_needs_one_env_per_task(tmp_path):
    model = _model("BPNNPolicy")
    model.save(tmp_path / "model")
    with pytest.raises(TypeError, match=r"holds 3 tasks .*one env per task"):
        MultiTaskPPO.load(tmp_path / "model.zip", env=make_reacher_tasks(n_envs=2, seed=0)[0])
    with pytest.raises(TypeError, match="envs once"):
        MultiTaskPPO.load(tmp_path / "model.zip", envs=make_reacher_tasks(n_envs=2), env=make_reacher_tasks(n_envs=2))


def test_interrupted_iteration_runs_again():
    """A callback that stops an iteration midway leaves its task requested for the next learn()."""
    from stable_baselines3.common.callbacks import BaseCallback

    class StopAtStep(BaseCallback):
        def __init__(self, step):
            super().__init__()
            self.step = step

        def _on_step(self):
            return self.num_timesteps < self.step

    model = _model("BPNNPolicy")
    model.learn(300, callback=ERPCallback())  # the jumpstart
    model.learn(10**6, callback=[ERPCallback(), StopAtStep(150)])  # stops inside the first main-loop rollout
    requested = model._requested_task
    assert len(model.history) == 3 and requested is not None
    model.learn(300, callback=ERPCallback())
    assert model.history[-1]["task"] == requested


def test_episode_budget_already_spent_warns_and_trains_nothing():
    model = _model("BPNNPolicy")
    model.learn(900, callback=ERPCallback())
    done = model.num_episodes
    with pytest.warns(UserWarning, match=r"counts the model's episodes.*StopTrainingOnEpisodes\(model.num_episodes \+ N\)"):
        model.learn(10**6, callback=[ERPCallback(), StopTrainingOnEpisodes(done)])
    assert model.num_episodes == done
    model.learn(10**6, callback=[ERPCallback(), StopTrainingOnEpisodes(done + 1)])
    assert model.num_episodes > done
