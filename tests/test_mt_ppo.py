import copy
import csv
from types import SimpleNamespace

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import unwrap_vec_normalize

from sb3_erp import (
    PAPER_HYPERPARAMS,
    ERPCallback,
    MultiTaskCallback,
    MultiTaskPPO,
    RandomTaskCallback,
    ScriptedTaskCallback,
    StopTrainingOnEpisodes,
)
from sb3_erp.common.multitask.record import IterationRecord
from sb3_erp.envs import make_reacher_tasks
from sb3_erp.mt_ppo.task_selection import least_squares_slope

SMALL = dict(n_steps=50, batch_size=50, n_epochs=1)  # 2 envs x 50 steps = 2 episodes a task an iteration


def small_model(jumpstart=1, policy="BPNNPolicy", seed=0, **kwargs):
    return MultiTaskPPO(
        policy, make_reacher_tasks(n_envs=2, seed=seed), jumpstart_iterations=jumpstart, seed=seed, **SMALL, **kwargs
    )


class StopAfter(MultiTaskCallback):
    def __init__(self, iterations):
        super().__init__()
        self.iterations = iterations

    def _on_iteration_end(self, record):
        return record["iteration"] < self.iterations


class Trace(BaseCallback):
    """Records every rollout (task, whether an update follows) and every train() call."""

    def __init__(self):
        super().__init__()
        self.events = []

    def _on_training_start(self):
        original = self.model.train

        def train(task=None):
            self.events.append(("train", task, self.model.policy.laterals_frozen))
            original(task)

        self.model.train = train

    def _on_rollout_start(self):
        self.starting = True

    def _on_step(self):
        if self.starting:  # a rollout's task: the env its first step's locals name
            env = self.locals["env"]
            self.events.append(("rollout", next(k for k, e in enumerate(self.model.task_envs) if e is env)))
            self.starting = False
        return True


def test_algorithm1_trace():
    """Jumpstart: each task alone, in order, laterals frozen, no evaluation. Main loop: the chosen
    task is rolled out and trained (laterals trainable), then every other task is rolled out."""
    model = small_model(jumpstart=2)
    trace = Trace()
    model.learn(10**9, callback=[trace, ScriptedTaskCallback([2, 0, 1, 1]), StopAfter(10)])
    expected = []
    for task in (0, 1, 2):
        expected += [("rollout", task), ("train", task, True)] * 2
    for task in (2, 0, 1, 1):
        expected += [("rollout", task), ("train", task, False)] + [("rollout", t) for t in range(3) if t != task]
    assert trace.events == expected
    assert [r["phase"] for r in model.history] == ["jumpstart"] * 6 + ["main"] * 4
    assert [r["task"] for r in model.history] == [0, 0, 1, 1, 2, 2, 2, 0, 1, 1]
    for r in model.history:
        recorded = [t for t in range(3) if r["return"][t] is not None]
        assert recorded == ([r["task"]] if r["phase"] == "jumpstart" else [0, 1, 2])


def test_budget_counts_every_step_and_episode():
    model = small_model(jumpstart=1)
    model.learn(total_timesteps=3 * 100 + 2 * 300, callback=ScriptedTaskCallback([0]))
    # Jumpstart iterations take 100 steps (one task), main ones 300 (one trained, two evaluated).
    assert [r["timesteps"] for r in model.history] == [100, 200, 300, 600, 900]
    assert [r["episodes"] for r in model.history] == [2, 4, 6, 12, 18]
    assert model.num_timesteps == 900

    model = small_model(jumpstart=1)
    model.learn(total_timesteps=10**9, callback=[RandomTaskCallback(), StopTrainingOnEpisodes(10)])
    assert model.history[-1]["episodes"] == 12 and model.iteration == 4


def test_returns_metrics_and_logger(tmp_path):
    model = small_model(jumpstart=1)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(10**9, callback=[ERPCallback(window=2), StopAfter(5)])
    record = model.history[-1]
    for key in ("return", "return_norm", "distance", "path_deviation"):
        assert all(v is not None and np.isfinite(v) for v in record[key]), key
    assert all(-200 < r < 0 for r in record["return"])  # raw returns: -distance - sum(a^2), 50 steps
    assert all(0 <= d < 0.5 for d in record["distance"])
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert len(rows) == 5
    for name in ("Reacher2DoF-v0", "Reacher3DoF-v0", "Reacher4DoF-v0"):
        assert float(rows[-1][f"task/{name}/return"]) == pytest.approx(record["return"][model.task_names.index(name)])
        assert f"task/{name}/erp" in rows[-1]
    assert rows[-1]["multitask/trained_task"] == str(record["task"])


def test_erp_slope_and_selection():
    x, y = [3, 4, 5, 6, 7], [1.0, 2.5, 2.0, 4.0, 6.0]
    w = len(x)
    eq2 = (w * sum(a * b for a, b in zip(x, y)) - sum(x) * sum(y)) / (w * sum(a * a for a in x) - sum(x) ** 2)
    assert least_squares_slope(x, y) == pytest.approx(eq2) == pytest.approx(np.polyfit(x, y, 1)[0])

    def record(k, returns):
        per_task = {"return_norm": returns, "return": returns, "erp": [None] * 3}
        return IterationRecord(iteration=k, episodes=0, timesteps=0, phase="main", task=0, per_task=per_task)

    history = [record(k, [float(k), 2.0 * k, -float(k)]) for k in range(1, 8)]
    stub = SimpleNamespace(history=history, n_tasks=3, task_rng=np.random.default_rng(0))
    stub.request_task = lambda t: setattr(stub, "requested", t)
    erp = ERPCallback(window=5)
    erp.model = stub
    assert erp.erp() == pytest.approx([1.0, 2.0, -1.0])
    erp._on_iteration_end(copy.deepcopy(history[-1]))
    assert stub.requested == 1
    absolute = ERPCallback(window=5, absolute=True)
    absolute.model = stub
    assert absolute.erp() == pytest.approx([1.0, 2.0, 1.0])

    soft = ERPCallback(selection="softmax", temperature=1.0)
    soft.model = stub
    picks = np.bincount([soft.select({"erp": [0.0, np.log(3.0), -50.0]}) for _ in range(4000)], minlength=3)
    assert picks[2] == 0 and picks[1] / picks[0] == pytest.approx(3.0, rel=0.15)
    greedy = ERPCallback(selection="epsilon", epsilon=0.3)
    greedy.model = stub
    picks = np.bincount([greedy.select({"erp": [0.0, 1.0, 0.5]}) for _ in range(4000)], minlength=3)
    assert picks[0] / 4000 == pytest.approx(0.1, abs=0.03) and picks[1] / 4000 == pytest.approx(0.8, abs=0.03)


def test_erp_callback_validates():
    with pytest.raises(ValueError, match="window"):
        ERPCallback(window=1)
    with pytest.raises(ValueError, match="selection"):
        ERPCallback(selection="greedy")
    with pytest.raises(ValueError, match="returns"):
        ERPCallback(returns="rescaled")


def test_default_selection_is_erp_and_only_one_selector():
    model = small_model(jumpstart=1)
    model.learn(10**9, callback=StopAfter(4))
    assert model.history[-1]["erp"] is not None
    with pytest.raises(ValueError, match="at most one task selection"):
        small_model().learn(1000, callback=[ERPCallback(), RandomTaskCallback()])


def test_composes_with_sb3_callbacks(tmp_path):
    class CountSteps(BaseCallback):
        def _on_step(self):
            return True

    counter = CountSteps()
    model = small_model(jumpstart=1)
    callbacks = CallbackList(
        [counter, CheckpointCallback(save_freq=150, save_path=str(tmp_path), name_prefix="ckpt"), ERPCallback(), StopAfter(5)]
    )
    model.learn(10**9, callback=callbacks, progress_bar=True)
    # One on_step per vectorised step of every rollout, training and evaluation alike.
    assert counter.n_calls == model.num_timesteps // 2
    checkpoints = sorted(tmp_path.glob("ckpt_*.zip"))
    assert len(checkpoints) == (model.num_timesteps // 2) // 150
    loaded = MultiTaskPPO.load(checkpoints[-1], envs=make_reacher_tasks(n_envs=2, seed=0))
    assert loaded.n_tasks == 3


def test_task_eval_callback_evaluates_one_task_without_changing_training(tmp_path):
    from sb3_erp import TaskEvalCallback

    def train(with_eval):
        model = small_model(jumpstart=1)
        callbacks = [ScriptedTaskCallback([2, 0]), StopAfter(6)]
        if with_eval:
            evals = [
                TaskEvalCallback(
                    make_reacher_tasks(n_envs=1, seed=9, dofs=(d,))[0],
                    task=k,
                    eval_freq=70,
                    n_eval_episodes=2,
                    best_model_save_path=str(tmp_path / f"best{k}"),
                    log_path=str(tmp_path / f"log{k}"),
                    verbose=0,
                )
                for k, d in enumerate((2, 3, 4))
            ]
            callbacks += evals
        model.learn(10**9, callback=callbacks)
        return model, evals if with_eval else None

    plain, _ = train(False)
    evaluated, evals = train(True)
    assert evaluated.history == plain.history  # evaluation changes nothing in training
    for k, ev in enumerate(evals):
        assert len(ev.evaluations_results) >= 2 and -200 < ev.last_mean_reward < 0
        assert (tmp_path / f"best{k}" / "best_model.zip").exists()
        assert ev.model.task == k and unwrap_vec_normalize(ev.eval_env) is None  # raw env, the view normalises


def test_save_load_continue_training(tmp_path):
    model = small_model(jumpstart=1)
    model.learn(10**9, callback=[ERPCallback(), StopAfter(5)])
    model.save(tmp_path / "m")
    stats = [unwrap_vec_normalize(e).obs_rms.mean.copy() for e in model.task_envs]
    assert not np.allclose(stats[0], stats[2])  # every task keeps its own normalisation
    loaded = MultiTaskPPO.load(tmp_path / "m.zip", envs=make_reacher_tasks(n_envs=2, seed=0))
    assert loaded.history == model.history and loaded.iteration == 5
    for env, mean in zip(loaded.task_envs, stats):
        np.testing.assert_array_equal(unwrap_vec_normalize(env).obs_rms.mean, mean)
    for a, b in zip(
        loaded.policy.optimizer.state_dict()["state"].values(), model.policy.optimizer.state_dict()["state"].values()
    ):
        np.testing.assert_array_equal(a["exp_avg"].numpy(), b["exp_avg"].numpy())
    loaded.learn(10**9, callback=[ERPCallback(), StopAfter(7)], reset_num_timesteps=False)
    assert [r["iteration"] for r in loaded.history] == list(range(1, 8))
    assert loaded.history[-1]["phase"] == "main"


def _params(model):
    return [p.detach().clone() for p in model.policy.parameters()]


@pytest.mark.parametrize("kind", ["checkpoint", "save"])
@pytest.mark.parametrize("policy", ["BPNNPolicy", "IndependentMlpPolicy"])
def test_checkpoint_continues_exactly(tmp_path, kind, policy):
    """Continuing from a checkpoint (or a save with restore_envs) gives the uninterrupted run."""
    from sb3_erp import ScriptedTaskCallback

    def callbacks(stop):
        return [ScriptedTaskCallback([2, 0, 0, 1]), StopAfter(stop)]

    full = small_model(jumpstart=1, policy=policy)
    full.learn(10**9, callback=callbacks(6))
    if kind == "checkpoint":
        full.save_checkpoint(tmp_path / "ckpt")
    else:
        full.save(tmp_path / "ckpt.zip")
    full.learn(10**9, callback=callbacks(9), reset_num_timesteps=False)

    envs = make_reacher_tasks(n_envs=2, seed=123)  # where they stand is restored, seeds and all
    if kind == "checkpoint":
        resumed = MultiTaskPPO.load_checkpoint(tmp_path / "ckpt", envs=envs)
    else:
        resumed = MultiTaskPPO.load(tmp_path / "ckpt.zip", envs=envs, restore_envs=True)
    assert len(resumed.history) == 6
    resumed.learn(10**9, callback=callbacks(9), reset_num_timesteps=False)
    assert resumed.history == full.history
    for a, b in zip(_params(resumed), _params(full)):
        assert th.equal(a, b)
    for a, b in zip(
        resumed.policy.optimizer.state_dict()["state"].values(), full.policy.optimizer.state_dict()["state"].values()
    ):
        assert all(th.equal(a[key], b[key]) for key in ("step", "exp_avg", "exp_avg_sq"))


def test_checkpoint_takes_closure_schedules(tmp_path):
    """rl-zoo3's "lin_" schedules are closures, which plain pickle cannot write."""
    from rl_zoo3.utils import linear_schedule

    model = small_model(jumpstart=1, learning_rate=linear_schedule(3e-4))
    model.learn(10**9, callback=StopAfter(2))
    model.save_checkpoint(tmp_path / "ckpt")
    loaded = MultiTaskPPO.load_checkpoint(tmp_path / "ckpt", envs=make_reacher_tasks(n_envs=2, seed=0))
    assert loaded.lr_schedule(0.5) == pytest.approx(1.5e-4) and loaded.history == model.history


def test_load_rejects_mismatched_envs(tmp_path):
    model = small_model(jumpstart=1)
    model.save(tmp_path / "m")
    with pytest.raises(ValueError, match="saved with 3 tasks, got 2"):
        MultiTaskPPO.load(tmp_path / "m.zip", envs=make_reacher_tasks(n_envs=2, dofs=(2, 3)))
    with pytest.raises(ValueError, match="task 1: saved action space"):
        MultiTaskPPO.load(tmp_path / "m.zip", envs=make_reacher_tasks(n_envs=2, dofs=(2, 4, 3)))


def test_constructor_validates():
    envs = make_reacher_tasks(n_envs=2)
    with pytest.raises(ValueError, match="batch_size must be at most a rollout of task 'Reacher2DoF-v0'"):
        MultiTaskPPO("BPNNPolicy", envs, n_steps=50, batch_size=500)
    with pytest.raises(TypeError, match="one VecEnv"):
        MultiTaskPPO("BPNNPolicy", envs[0])
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env

    # Observations of other sizes are padded onto one input (no longer an error).
    model = MultiTaskPPO(
        "BPNNPolicy", [envs[0], make_vec_env(gym.make, env_kwargs={"id": "Reacher-v5"})], n_steps=50, batch_size=50
    )
    assert model.observation_layout == {"Reacher2DoF-v0": (0, 16), "Reacher-v5": (0, 10)}


def test_env_ids_make_differently_seeded_tasks():
    # Reacher-v5 and our 2-DoF arm are the same env: only their seeds can tell the tasks apart.
    model = MultiTaskPPO("BPNNPolicy", ["Reacher-v5", "sb3_erp/Reacher2DoF-v0"], n_envs=2, n_steps=50, batch_size=50, seed=0)
    assert model.task_names == ["Reacher-v5", "Reacher2DoF-v0"]
    first = [env.reset() for env in model.task_envs]
    assert first[0].shape == first[1].shape == (2, 10) and not np.allclose(first[0], first[1])


def test_evaluation_can_leave_normalization_alone():
    model = small_model(jumpstart=1, eval_updates_normalization=False)
    model.learn(10**9, callback=[ScriptedTaskCallback([0]), StopAfter(3)])
    counts = [unwrap_vec_normalize(e).obs_rms.count for e in model.task_envs]
    model.learn(10**9, callback=[ScriptedTaskCallback([0]), StopAfter(5)], reset_num_timesteps=False)
    after = [unwrap_vec_normalize(e).obs_rms.count for e in model.task_envs]
    assert after[0] > counts[0] and after[1:] == counts[1:]


def test_same_seed_same_history():
    def run():
        model = small_model(jumpstart=1, seed=3)
        model.learn(10**9, callback=[ERPCallback(selection="softmax"), StopAfter(6)])
        return model.history

    assert run() == run()


def test_random_mlp_tasks_never_influence_each_other():
    """Without laterals, training any task leaves every other task's actions and values unchanged."""
    import torch as th

    model = small_model(jumpstart=1, policy="IndependentMlpPolicy")
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(9, 16)), dtype=th.float32)

    def outputs():
        out = []
        for task in range(3):
            with th.no_grad():
                out.append(
                    (
                        model.policy.get_distribution(obs, task=task).distribution.mean.clone(),
                        model.policy.predict_values(obs, task=task).clone(),
                    )
                )
        return out

    class Check(MultiTaskCallback):
        def _on_training_start(self):
            self.before = outputs()

        def _on_iteration_end(self, record):
            after = outputs()
            for task in range(3):
                changed = not th.equal(after[task][0], self.before[task][0])
                assert changed == (task == record["task"]), (record["iteration"], task)
                assert th.equal(after[task][1], self.before[task][1]) == (task != record["task"])
            self.before = after
            return record["iteration"] < 7

    model.learn(10**9, callback=[RandomTaskCallback(), Check()])
    assert model.iteration == 7


@pytest.mark.slow
def test_real_run_improves_every_task():
    """The paper's settings on the three reachers: every task's return rises clearly."""
    model = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=8, seed=0), seed=0, **PAPER_HYPERPARAMS)
    model.learn(10**9, callback=[ERPCallback(), StopAfter(150)])
    for task in range(3):
        returns = [r["return"][task] for r in model.history if r["return"][task] is not None]
        assert np.mean(returns[-5:]) > np.mean(returns[:5]) + 10, (task, returns[:5], returns[-5:])


def test_more_evaluation_rollouts_average_more_episodes_and_count_in_the_budget():
    model = small_model(jumpstart=1, eval_rollouts=3)
    model.learn(10**9, callback=[ScriptedTaskCallback([0]), StopAfter(5)])
    episodes = [r["episodes"] for r in model.history]
    # Jumpstart: 2 episodes an iteration (the trained task only); main loop: 2 trained + 2 x 3 x 2 evaluated.
    assert np.diff(episodes).tolist() == [2, 2, 14, 14]
    assert model.history[-1]["timesteps"] == 50 * episodes[-1]
    with pytest.raises(ValueError, match="eval_rollouts"):
        small_model(eval_rollouts=0)


def test_eval_every_evaluates_the_others_every_kth_main_iteration_and_erp_uses_what_was_recorded():
    model = small_model(jumpstart=2, eval_every=3)
    erp = ERPCallback(window=2)
    model.learn(10**9, callback=[erp, StopAfter(6 + 7)])
    main = [r for r in model.history if r["phase"] == "main"]
    assert len(main) == 7
    for m, record in enumerate(main):
        recorded = [v is not None for v in record["return"]]
        assert recorded == [True] * 3 if m % 3 == 0 else recorded.count(True) == 1 and recorded[record["task"]]
    # Budget: 2 episodes for the trained task, 2 x 2 more when the others are evaluated.
    assert np.diff([r["episodes"] for r in model.history[5:]]).tolist() == [6, 2, 2, 6, 2, 2, 6]
    # ERP of each task: the slope of its last 2 recorded returns, against the iterations they were recorded at.
    for task in range(3):
        points = [(r["iteration"], r["return_norm"][task]) for r in model.history if r["return_norm"][task] is not None]
        (x0, y0), (x1, y1) = points[-2:]
        assert model.history[-1]["erp"][task] == pytest.approx((y1 - y0) / (x1 - x0))
    with pytest.raises(ValueError, match="eval_every"):
        small_model(eval_every=0)
