"""Using a trained model: per-task predict, SB3's evaluation tools on a task view, loading without
envs, per-task monitoring."""

import csv

import numpy as np
import pytest
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure

from sb3_erp import MultiTaskPPO, ScriptedTaskCallback, StopTrainingOnEpisodes, TaskEvalCallback
from sb3_erp.common.multitask.callbacks import EpisodeProgressBarCallback
from sb3_erp.common.multitask.normalization import TaskNormalizers
from sb3_erp.envs import make_reacher_tasks
from tests.test_mt_ppo import SMALL, StopAfter, small_model

NAMES = ["Reacher2DoF-v0", "Reacher3DoF-v0", "Reacher4DoF-v0"]


@pytest.fixture(scope="module")
def trained():
    model = small_model(jumpstart=1)
    model.learn(10**9, callback=[ScriptedTaskCallback([2, 0, 1]), StopAfter(6)])
    return model


def _raw_obs(task: int, n: int = 5, seed: int = 3) -> np.ndarray:
    env = make_reacher_tasks(n_envs=n, seed=seed, dofs=(task + 2,))[0]
    obs = env.reset()
    for _ in range(7):  # away from the initial pose
        obs, *_ = env.step(np.stack([env.action_space.sample() for _ in range(n)]))
    return obs


@pytest.mark.parametrize("task", [0, 1, 2])
def test_predict_normalises_raw_observations_with_the_tasks_statistics(trained, task):
    obs = _raw_obs(task)
    expected = trained.policy.predict(trained.task_normalization(task).normalize_obs(obs), deterministic=True, task=task)[0]
    for key in (task, NAMES[task]):
        actions, _ = trained.predict(obs, deterministic=True, task=key)
        assert actions.shape == (5, task + 2)
        np.testing.assert_array_equal(actions, expected)
    # The statistics matter: raw observations fed straight to the head act differently.
    assert not np.allclose(trained.policy.predict(obs, deterministic=True, task=task)[0], expected)
    # One observation in, one action out (a batch of one may round differently in the matmul).
    np.testing.assert_allclose(trained.predict(obs[0], deterministic=True, task=task)[0], expected[0], rtol=1e-5, atol=1e-8)


def test_predict_does_not_depend_on_the_training_loops_task(trained):
    obs = _raw_obs(0)
    before = trained.predict(obs, deterministic=True, task=0)[0]
    trained.policy.set_task(2)  # the training loop's head and freezing on task 2
    np.testing.assert_array_equal(trained.predict(obs, deterministic=True, task=0)[0], before)


def test_predict_without_a_task_is_an_error_listing_the_tasks(trained):
    with pytest.raises(ValueError, match="3 tasks, so predict needs task=") as error:
        trained.predict(_raw_obs(0))
    for name in NAMES:
        assert name in str(error.value)
    with pytest.raises(ValueError, match="no task named 'Reacher5DoF-v0'"):
        trained.predict(_raw_obs(0), task="Reacher5DoF-v0")
    with pytest.raises(ValueError, match=r"index in 0\.\.2"):
        trained.predict(_raw_obs(0), task=3)
    with pytest.raises(ValueError, match="'Reacher3DoF-v0' observes shape"):
        trained.predict(np.zeros((2, 10)), task=1)


def test_one_task_model_predicts_without_a_task():
    model = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0, dofs=(3,)), jumpstart_iterations=0, **SMALL)
    obs = _raw_obs(1)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True, task=0)[0])


@pytest.mark.parametrize("task", [0, 2])
def test_evaluate_policy_on_a_task_view_equals_task_eval_callback(trained, task, tmp_path):
    def env():
        return make_reacher_tasks(n_envs=2, seed=42, dofs=(task + 2,))[0]

    callback = TaskEvalCallback(env(), task=NAMES[task], eval_freq=1, n_eval_episodes=4, log_path=str(tmp_path / "log"))
    callback.init_callback(trained)
    callback.on_step()
    returns, lengths = evaluate_policy(
        trained.task_policy(task), env(), n_eval_episodes=4, deterministic=True, return_episode_rewards=True
    )
    assert lengths == [50] * 4
    assert callback.evaluations_results == [returns]  # the same episodes, return for return
    # The raw returns: the same episodes stepped by hand with predict give the same numbers.
    manual = env()
    obs, totals, finished = manual.reset(), np.zeros(2), []
    while len(finished) < 4:
        obs, rewards, dones, _ = manual.step(trained.predict(obs, deterministic=True, task=task)[0])
        totals += rewards
        for i in np.flatnonzero(dones):
            finished.append(totals[i])
            totals[i] = 0
    np.testing.assert_allclose(sorted(finished), sorted(returns), atol=1e-4)  # float32 step rewards


def test_stock_eval_callback_on_a_task_view_of_same_shaped_tasks(tmp_path):
    # Two tasks with the same spaces: a wrong head would evaluate without any error.
    envs = make_reacher_tasks(n_envs=2, seed=0, dofs=(3, 3))
    model = MultiTaskPPO("BPNNPolicy", envs, task_names=["left", "right"], jumpstart_iterations=2, seed=0, **SMALL)
    model.learn(10**9, callback=[ScriptedTaskCallback([0]), StopAfter(4)])
    results = {}
    for name in ("left", "right"):
        callback = EvalCallback(make_reacher_tasks(n_envs=2, seed=5, dofs=(3,))[0], eval_freq=1, n_eval_episodes=4)
        callback.init_callback(model.task_policy(name))
        callback.on_step()
        truth = evaluate_policy(model.task_policy(name), make_reacher_tasks(n_envs=2, seed=5, dofs=(3,))[0], 4)[0]
        assert callback.last_mean_reward == pytest.approx(truth, abs=1e-12)
        results[name] = callback.last_mean_reward
    assert results["left"] != results["right"]
    # Inside learn, SB3's EvalCallback cannot know which task: refused up front.
    stock = EvalCallback(make_reacher_tasks(n_envs=2, seed=5, dofs=(3,))[0], eval_freq=10)
    with pytest.raises(ValueError, match="TaskEvalCallback"):
        model.learn(10**9, callback=[stock, StopAfter(5)], reset_num_timesteps=False)


def test_model_loaded_without_envs_predicts_every_task(trained, tmp_path):
    trained.save(tmp_path / "model.zip")
    loaded = MultiTaskPPO.load(tmp_path / "model.zip")
    assert loaded.task_names == NAMES and loaded.n_tasks == 3 and loaded.task_envs == []
    for task in range(3):
        obs = _raw_obs(task)
        for deterministic in (True, False):
            trained.set_random_seed(7)
            expected = trained.predict(obs, deterministic=deterministic, task=task)[0]
            loaded.set_random_seed(7)
            np.testing.assert_array_equal(loaded.predict(obs, deterministic=deterministic, task=task)[0], expected)
    with pytest.raises(RuntimeError, match=r"loaded without envs.*MultiTaskPPO.load\(path, envs="):
        loaded.learn(1000)
    # Saved again without envs, it still holds every task's statistics.
    loaded.save(tmp_path / "again.zip")
    again = MultiTaskPPO.load(tmp_path / "again.zip")
    obs = _raw_obs(2)
    np.testing.assert_array_equal(
        again.predict(obs, deterministic=True, task=2)[0], trained.predict(obs, deterministic=True, task=2)[0]
    )
    # And it can be put back on envs to train.
    resumed = MultiTaskPPO.load(tmp_path / "again.zip", envs=make_reacher_tasks(n_envs=2, seed=0))
    np.testing.assert_array_equal(
        resumed.predict(obs, deterministic=True, task=2)[0], trained.predict(obs, deterministic=True, task=2)[0]
    )


def test_task_eval_callbacks_log_distinct_tags_and_name_their_task(tmp_path, capsys):
    model = small_model(jumpstart=1)
    model.set_logger(configure(str(tmp_path / "logs"), ["csv"]))
    evals = [
        TaskEvalCallback(
            make_reacher_tasks(n_envs=1, seed=9, dofs=(d,))[0], task=k, eval_freq=60, n_eval_episodes=1, verbose=1
        )
        for k, d in ((0, 2), (2, 4))
    ]
    model.learn(10**9, callback=[ScriptedTaskCallback([0]), StopAfter(4), *evals])
    with open(tmp_path / "logs" / "progress.csv") as f:
        header = next(csv.reader(f))
    for name in ("Reacher2DoF-v0", "Reacher4DoF-v0"):
        assert f"eval/{name}/mean_reward" in header and f"eval/{name}/mean_ep_length" in header
    assert "eval/mean_reward" not in header
    printed = capsys.readouterr().out
    assert "[Reacher2DoF-v0] Eval num_timesteps=" in printed and "[Reacher4DoF-v0] Eval num_timesteps=" in printed


def test_checkpoint_callback_saves_every_tasks_normalization(tmp_path):
    model = small_model(jumpstart=1)
    checkpoints = CheckpointCallback(save_freq=100, save_path=str(tmp_path), save_vecnormalize=True)
    model.learn(10**9, callback=[ScriptedTaskCallback([1]), StopAfter(4), checkpoints])
    files = sorted(tmp_path.glob("rl_model_vecnormalize_*.pkl"), key=lambda p: int(p.stem.split("_")[-2]))
    assert files
    normalizers = TaskNormalizers.load(files[-1])
    assert normalizers.task_names == NAMES
    # The last file was written at the last checkpoint step; every task has its own statistics.
    means = [normalizers[name].obs_rms.mean for name in NAMES]
    assert not np.allclose(means[0], means[2])
    assert model.get_vec_normalize_env(task=1) is model.task_envs[1].venv
    with pytest.raises(ValueError, match=r"not a (readable )?task normalisation file"):
        TaskNormalizers.load(tmp_path / files[-1].name.replace("vecnormalize_", "").replace(".pkl", ".zip"))


def test_progress_bar_counts_episodes_against_the_budget():
    from stable_baselines3.common.callbacks import ProgressBarCallback

    from sb3_erp.mt_ppo.learn_callbacks import iter_callbacks

    model = small_model(jumpstart=1)
    roots = []
    original = model._init_callback

    def keep_root(callback, progress_bar=False):
        roots.append(original(callback, progress_bar))
        return roots[-1]

    model._init_callback = keep_root
    model.learn(10**9, callback=[ScriptedTaskCallback([0]), StopTrainingOnEpisodes(40)], progress_bar=True)
    callbacks = list(iter_callbacks(roots[0]))
    bars = [c for c in callbacks if isinstance(c, EpisodeProgressBarCallback)]
    assert [(bar.pbar.total, bar.pbar.n) for bar in bars] == [(40, 40)]
    assert not any(type(c) is ProgressBarCallback for c in callbacks)  # no timestep bar beside it
    assert model.num_episodes >= 40


def test_set_parameters_carries_every_tasks_normalisation(trained, tmp_path):
    """A model given another's get_parameters predicts as it does on raw observations (the
    default normalize=True), also through a saved file, and into a model loaded without envs."""
    obs = [_raw_obs(task) for task in range(trained.n_tasks)]
    expected = [trained.predict(o, task=task, deterministic=True)[0] for task, o in enumerate(obs)]
    fresh = small_model(seed=7)
    assert any(
        not np.array_equal(fresh.predict(o, task=task, deterministic=True)[0], expected[task]) for task, o in enumerate(obs)
    )
    fresh.set_parameters(trained.get_parameters())
    for task, o in enumerate(obs):
        np.testing.assert_array_equal(fresh.predict(o, task=task, deterministic=True)[0], expected[task])
        mine, theirs = fresh.task_normalization(task), trained.task_normalization(task)
        np.testing.assert_array_equal(mine.obs_rms.mean, theirs.obs_rms.mean)
        assert mine.ret_rms.var == theirs.ret_rms.var and mine.obs_rms.count == theirs.obs_rms.count
    trained.save(tmp_path / "model.zip")
    other = small_model(seed=8)
    other.set_parameters(str(tmp_path / "model.zip"))
    detached = MultiTaskPPO.load(tmp_path / "model.zip")
    detached.set_parameters(other.get_parameters())
    for task, o in enumerate(obs):
        np.testing.assert_array_equal(other.predict(o, task=task, deterministic=True)[0], expected[task])
        np.testing.assert_array_equal(detached.predict(o, task=task, deterministic=True)[0], expected[task])


def test_set_parameters_refuses_normalisation_the_model_does_not_have(trained):
    plain = small_model(seed=1, normalize=False)
    with pytest.raises(ValueError, match="hold normalisation statistics and this model does not normalise"):
        plain.set_parameters(trained.get_parameters())
