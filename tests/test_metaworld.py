"""Meta-World adapter: spaces, episodes, is_success, seeding, a short run, the protocol.

Most tests need metaworld (``pip install "sb3-erp[metaworld]"``; CI installs it in its own
environment, as it pins MuJoCo) and skip without it; the config checks run either way.
"""

import builtins

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_erp import MultiTaskPPO, ScriptedTaskCallback
from sb3_erp.envs import make_task_vec_env
from sb3_erp.envs import metaworld as mw
from sb3_erp.experiments.config import ConfigError, validate
from sb3_erp.experiments.report import ReportError

needs_metaworld = pytest.mark.skipif(not mw.available(), reason='needs metaworld: pip install "sb3-erp[metaworld]"')
TWO = ["reach-v3", "drawer-close-v3"]


def _run(venv, steps, policy=None):
    obs = venv.reset()
    history = []
    for _ in range(steps):
        actions = policy(obs) if policy is not None else np.zeros((venv.num_envs, 4), dtype=np.float32) + 0.3
        obs, rewards, dones, infos = venv.step(actions)
        history.append((obs.copy(), rewards.copy(), dones.copy(), infos))
    return history


@needs_metaworld
def test_spaces_names_and_episode_length():
    envs = mw.make_metaworld_tasks(TWO, n_envs=2, seed=0)
    assert len(envs) == 2
    for env in envs:
        assert env.observation_space.shape == (39,)
        assert env.action_space == spaces.Box(-1, 1, (4,), dtype=np.float32)
    model = MultiTaskPPO("IndependentMlpPolicy", envs, n_steps=500, batch_size=250, seed=0)
    assert model.task_names == TWO  # one registration, many tasks: named by env_name
    history = _run(envs[0], 1000)
    done_steps = [t for t, (_, _, dones, _) in enumerate(history) if dones.any()]
    assert done_steps == [499, 999]  # 500-step episodes, nothing terminates on success
    for t, (_, _, _, infos) in enumerate(history):
        for info in infos:
            assert ("is_success" in info) == (t in done_steps)
            if t in done_steps:
                assert info["TimeLimit.truncated"] and info["episode"]["l"] == 500


@needs_metaworld
def test_is_success_is_success_at_any_step():
    """The scripted reach policy reaches the goal early; the episode counts as a success even if
    a later step is not (is_success is 1), and random-ish actions fail (0)."""
    from metaworld.policies import ENV_POLICY_MAP

    venv = mw.make_metaworld_tasks(["reach-v3"], n_envs=2, seed=3)[0]
    expert = ENV_POLICY_MAP["reach-v3"]()
    history = _run(venv, 500, lambda obs: np.stack([expert.get_action(o) for o in obs]))
    per_step = np.array([[info["success"] for info in infos] for _, _, _, infos in history])
    final = [info["is_success"] for info in history[-1][3]]
    assert final == [1.0, 1.0] and per_step.any(axis=0).all()
    still = _run(venv, 500)  # a constant push: never reaches
    assert [info["is_success"] for info in still[-1][3]] == [0.0, 0.0]

    class Flicker(gym.Env):
        """success 1 at step 3 only."""

        observation_space = spaces.Box(-1, 1, (1,))
        action_space = spaces.Box(-1, 1, (1,))

        def seed(self, seed):
            self.seeded = seed

        def reset(self, seed=None, options=None):
            self.t = 0
            return np.zeros(1, dtype=np.float32), {}

        def step(self, action):
            self.t += 1
            return np.zeros(1, dtype=np.float32), 0.0, False, self.t == 6, {"success": float(self.t == 3)}

    env = mw.MetaWorldTask(Flicker())
    env.reset(seed=7)
    assert env.unwrapped.seeded == 7  # reset seeds reach the task (metaworld itself ignores them)
    infos = [env.step(np.zeros(1))[4] for _ in range(6)]
    assert [("is_success" in i) for i in infos] == [False] * 5 + [True] and infos[-1]["is_success"] == 1.0


@needs_metaworld
def test_same_seed_same_goals_other_seed_other_goals():
    def goals(seed, reseed=None):
        venv = mw.make_metaworld_tasks(["reach-v3"], n_envs=2, seed=seed)[0]
        if reseed is not None:
            venv.seed(reseed)
        history = _run(venv, 1500)
        return np.array([obs[:, -3:] for obs, *_ in history])  # the goal, in the observation

    a, b, c = goals(0), goals(0), goals(1)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert not np.allclose(a[:, 0], a[:, 1])  # the copies choose goals of their own
    assert len({tuple(np.round(g, 6)) for g in a[:-1, 0]}) == 3  # a new goal every episode (the last step shows the next)
    np.testing.assert_array_equal(goals(5, reseed=0), a)  # VecEnv.seed re-seeds, as SB3 does


@needs_metaworld
def test_short_run_saves_loads_and_evaluates(tmp_path):
    envs = mw.make_metaworld_tasks(TWO, n_envs=2, seed=0)
    model = MultiTaskPPO(
        "BPNNPolicy",
        envs,
        jumpstart_iterations=2,
        eval_every=2,
        n_steps=500,
        batch_size=250,
        n_epochs=1,
        policy_kwargs=dict(net_arch=[16, 16]),
        seed=0,
    )
    model.learn(9_000, callback=[ScriptedTaskCallback([0, 1, 0])])
    assert [h["phase"] for h in model.history].count("main") == 3
    assert model.history[-1]["success_rate"][0] is not None
    model.save(tmp_path / "mw.zip")
    loaded = MultiTaskPPO.load(tmp_path / "mw.zip")
    obs = envs[1].reset()
    np.testing.assert_allclose(
        loaded.predict(obs, task="drawer-close-v3", deterministic=True)[0],
        model.predict(obs, task="drawer-close-v3", deterministic=True)[0],
    )
    result = mw.evaluate_success(loaded, n_episodes=50, n_envs=10)
    assert set(result["success"]) == set(TWO)
    assert all(0.0 <= v <= 1.0 for v in result["success"].values())
    assert result["mean_success"] == pytest.approx(np.mean(list(result["success"].values())))
    with pytest.raises(ValueError, match="multiple of n_envs"):
        mw.evaluate_success(loaded, n_episodes=50, n_envs=8)
    # A run's evaluation takes any episode count (as many copies as divide it, at most 10).
    from sb3_erp.experiments.metaworld_report import evaluate_run

    run = tmp_path / "run"
    run.mkdir()
    model.save(run / "final_model.zip")
    (run / "metrics.csv").write_text("iteration,episodes,timesteps,phase,task\n1,4,2000,main,a\n")
    assert evaluate_run(run, episodes=5)["episodes_per_task"] == 5
    # Sampled actions, as in training: seeded (the same twice, torch's generator left as it was),
    # in a file of their own, and not the mean action's episodes.
    state = th.random.get_rng_state()
    sampled = evaluate_run(run, episodes=10, actions="sampled")
    assert th.equal(th.random.get_rng_state(), state)
    assert (run / "metaworld_eval_sampled.json").is_file() and (run / "metaworld_eval.json").is_file()
    again = evaluate_run(run, episodes=10, actions="sampled", overwrite=True)
    assert again["return"] == sampled["return"]
    assert sampled["return"] != evaluate_run(run, episodes=10, overwrite=True)["return"]
    # One episode per goal, in a file of its own: no goal is drawn, so the mean action's outcome
    # does not depend on the evaluation's seed, where drawn goals do.
    each = evaluate_run(run, episodes=10, goals="each")
    assert each["goals"] == "each" and (run / "metaworld_eval_each_goal.json").is_file()
    first_ten = [mw.evaluate_success(loaded, ["reach-v3"], 10, seed=s, goals="each")["return"] for s in (1, 2)]
    drawn = [mw.evaluate_success(loaded, ["reach-v3"], 10, seed=s)["return"] for s in (1, 2)]
    assert first_ten[0] == first_ten[1] and drawn[0] != drawn[1]


@needs_metaworld
@pytest.mark.parametrize("fast", [False, True])
def test_copies_share_the_benchmark_metaworld_would_build(fast):
    """The copies of a task share one cached MT1 benchmark: the same 50 goals as metaworld's own
    gym.make with that seed, and metaworld's MT1 is left as it was."""
    import metaworld

    original = metaworld.MT1
    venv = mw.make_metaworld_tasks(["window-open-v3"], n_envs=2, seed=0, benchmark_seed=4, fast=fast)[0]
    assert metaworld.MT1 is original
    plain = gym.make("Meta-World/MT1", env_name="window-open-v3", seed=4)
    expected = [t.data for t in plain.get_wrapper_attr("tasks")]
    if fast:
        assert [t.data for t in venv.tasks] == expected
    else:
        for env in venv.envs:
            assert [t.data for t in env.get_wrapper_attr("tasks")] == expected


@needs_metaworld
@pytest.mark.parametrize("fast", [False, True])
def test_reset_option_goal_puts_each_copy_at_that_goal_variation(fast):
    """SB3's set_options({"goal": g}): the next reset starts at goal variation g, on either env,
    with no draw (the copies' later goals are as if the reset had drawn nothing); bad options name
    themselves."""
    venv = mw.make_metaworld_tasks(["reach-v3"], n_envs=3, seed=0, fast=fast)[0]
    tasks = venv.get_attr("tasks", [0])[0]
    assert len(tasks) == 50

    def goal_of(task):  # the goal a variation puts in the observation
        env = gym.make("Meta-World/MT1", env_name="reach-v3", seed=0, disable_env_checker=True).unwrapped
        env.set_task(task)
        return env.reset()[0][-3:]

    venv.set_options([{"goal": 7}, {"goal": 7}, {"goal": 42}])
    obs = venv.reset()
    np.testing.assert_array_equal(obs[0, -3:], goal_of(tasks[7]))
    np.testing.assert_array_equal(obs[1, -3:], goal_of(tasks[7]))
    np.testing.assert_array_equal(obs[2, -3:], goal_of(tasks[42]))
    other = mw.make_metaworld_tasks(["reach-v3"], n_envs=3, seed=0, fast=not fast)[0]
    other.set_options([{"goal": 7}, {"goal": 7}, {"goal": 42}])
    np.testing.assert_array_equal(other.reset(), obs)
    later = _run(venv, 1000)  # the options held for one reset only: the next goals are drawn
    np.testing.assert_array_equal(np.array([o for o, *_ in _run(other, 1000)]), np.array([o for o, *_ in later]))
    assert len({tuple(o[0, -3:]) for o, *_ in later}) > 1
    for bad, match in (({"goal": 50}, "goal variations"), ({"goal": 1.0}, "goal variations"), ({"level": 1}, "'goal' only")):
        venv.set_options(bad)
        with pytest.raises(ValueError, match=match):
            venv.reset()
    if fast:
        # One bad copy: no copy resets and none keeps its goal, so the next resets draw as if
        # none had been asked for (SB3's DummyVecEnv resets the copies before the bad one).
        fresh, untouched = (mw.make_metaworld_tasks(["reach-v3"], n_envs=3, seed=0)[0] for _ in range(2))
        fresh.reset(), untouched.reset()  # the seeds used up: later resets draw from the copies' generators
        fresh.set_options([{"goal": 3}, {}, {"goal": -1}])
        with pytest.raises(ValueError, match="goal variations, got -1"):
            fresh.reset()
        fresh.set_options(None)
        np.testing.assert_array_equal(fresh.reset(), untouched.reset())
        np.testing.assert_array_equal(*(np.array([o for o, *_ in _run(v, 600)]) for v in (fresh, untouched)))


class _StandStill:
    """A model that does not move and records, task by task, the goal in each episode's first
    observation (episodes are 500 steps, so every 500th call starts new ones)."""

    def __init__(self, names):
        self.task_names = names
        self.calls = 0
        self.starts = []

    def predict(self, obs, task, deterministic=True):
        if self.calls % 500 == 0:
            self.starts += [tuple(goal) for goal in obs[:, -3:]]
        self.calls += 1
        return np.zeros((len(obs), 4), dtype=np.float32), None


@needs_metaworld
def test_evaluation_of_each_goal_runs_one_episode_per_goal_variation():
    """goals='each': 50 episodes, the task's 50 goal variations once each; goals='random': drawn,
    so some repeat; an episode count that is not a multiple of the variations is refused."""
    tasks = mw.make_metaworld_tasks(["reach-v3"], n_envs=1, seed=0)[0].get_attr("tasks", [0])[0]
    env = gym.make("Meta-World/MT1", env_name="reach-v3", seed=0, disable_env_checker=True).unwrapped
    goals = []
    for task in tasks:
        env.set_task(task)
        goals.append(tuple(env.reset()[0][-3:]))
    assert len(set(goals)) == 50
    model = _StandStill(["reach-v3"])
    each = mw.evaluate_success(model, n_episodes=50, n_envs=10, goals="each")
    assert sorted(model.starts) == sorted(goals)  # each once
    assert set(each) == {"success", "return", "mean_success"}
    model = _StandStill(["reach-v3"])
    mw.evaluate_success(model, n_episodes=50, n_envs=10)
    assert set(model.starts) <= set(goals) and len(set(model.starts)) < 50  # drawn: some twice
    for fast in (True, False):  # on metaworld's own envs too
        model = _StandStill(["reach-v3"])
        mw.evaluate_success(model, n_episodes=20, n_envs=10, goals="each", fast=fast)
        assert model.starts == goals[:20]  # fewer episodes than variations: the first ones, in order
    with pytest.raises(ValueError, match="at most or a multiple of reach-v3's 50 goal variations"):
        mw.evaluate_success(model, n_episodes=60, n_envs=10, goals="each")
    with pytest.raises(ValueError, match="goals must be one of"):
        mw.evaluate_success(model, goals="all")


@needs_metaworld
def test_ids_everywhere():
    venv = make_task_vec_env("Meta-World/window-open-v3", 2, seed=0)
    assert venv.observation_space.shape == (39,)
    assert mw.task_names("MT10")[:2] == ["reach-v3", "push-v3"] and len(mw.task_names("MT50")) == 50
    config = validate(
        {"envs": ["Meta-World/MT10"], "policy": "SharedMlpPolicy", "jumpstart_iterations": 0, "n_timesteps": 10**6}
    )
    assert config.envs == ["Meta-World/" + n for n in mw.task_names("MT10")]
    with pytest.raises(ConfigError, match=r"reach-v2.*did you mean 'reach-v3'"):
        validate({"envs": ["Meta-World/reach-v2"]})
    with pytest.raises(ValueError, match="not a Meta-World v3 task"):
        mw.make_metaworld_tasks(["pusher"], n_envs=1)


def test_without_metaworld_the_error_says_how_to_install(monkeypatch):
    real_import = builtins.__import__

    def no_metaworld(name, *args, **kwargs):
        if name == "metaworld" or name.startswith("metaworld."):
            raise ImportError("No module named 'metaworld'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_metaworld)
    assert not mw.available()
    with pytest.raises(ConfigError, match=r'envs: .*pip install "sb3-erp\[metaworld\]"'):
        validate({"envs": ["Meta-World/reach-v3"]})
    with pytest.raises(ImportError, match="sb3-erp"):
        mw.make_metaworld_tasks(["reach-v3"])


@pytest.mark.parametrize(
    ("starts", "known"),
    [((1, 3), True), ((1, 2), True), ((3,), False), ((1, 4), False)],
    ids=["restarted", "iteration-redone", "started-elsewhere", "gap"],
)
def test_wall_time_sums_restarts_and_refuses_missing_iterations(tmp_path, starts, known):
    from sb3_erp.experiments.metaworld_report import wall_time

    # Each (re)start's SB3 log: one row an iteration, time since that start; two rows each.
    for k, first in enumerate(starts):
        log = tmp_path / "sb3_logs" / f"{k:02d}"
        log.mkdir(parents=True)
        rows = [f"{first + i},{10 * (i + 1) + 5 * k}" for i in range(2)]
        (log / "progress.csv").write_text("time/iterations,time/time_elapsed\n" + "\n".join(rows) + "\n")
    # Logs from iteration 1 on, each restart at most one past the last logged iteration: the
    # starts' last elapsed times summed (20 + 25 + ...); a part trained elsewhere: unknown.
    assert wall_time(tmp_path) == (float(sum(20 + 5 * k for k in range(len(starts)))) if known else None)


def test_report_reads_evaluations_and_aggregates_over_seeds(tmp_path):
    """The report from committed records (no metaworld needed): per-task means, mean ± std and
    IQM over seeds, and the success curves recorded during training."""
    import json

    from sb3_erp.experiments.metaworld_report import success_curves, write_metaworld_report

    rates = {"erp-bpnn": [(0.5, 1.0), (0.0, 1.0), (1.0, 1.0)], "mtppo": [(0.0, 0.5)]}
    for method, seeds in rates.items():
        for seed, (a, b) in enumerate(seeds):
            run = tmp_path / method / f"seed{seed}"
            run.mkdir(parents=True)
            (run / "STATUS").write_text("finished\n")
            policy = "SharedMlpPolicy" if method == "mtppo" else "BPNNPolicy"
            jump = 0 if method == "mtppo" else 20
            (run / "config.yml").write_text(
                "envs: [CartPole-v1]\nn_envs: 4\nn_steps: 500\nbatch_size: 250\n"
                f"policy: {policy}\njumpstart_iterations: {jump}\n"
            )
            (run / "metrics.csv").write_text(
                "iteration,episodes,timesteps,phase,task,a/best_return,a/success_rate,b/best_return,b/success_rate\n"
                "1,4,2000,main,a,1,0.0,,\n2,8,4000,main,b,1,,1,0.5\n3,16,8000,main,a,1,1.0,1,\n"
            )
            (run / "metaworld_eval.json").write_text(
                json.dumps(
                    # erp-bpnn seed 2's wall time unknown (trained partly on another machine)
                    {"success": {"a": a, "b": b}, "mean_success": (a + b) / 2, "timesteps": 6000}
                    | {"wall_time_s": None if (method, seed) == ("erp-bpnn", 2) else 60.0}
                )
            )
    text = write_metaworld_report(tmp_path, evaluate=False, bootstrap_reps=200)
    erp = next(line for line in text.splitlines() if line.startswith("| erp-bpnn |"))
    # a: 50%, b: 100% over seeds; mean over tasks per seed 75, 50, 100 -> mean 75.0, sample std 25.0;
    # rliable's IQM over the 6 run x task scores 0, 50, 100, 100, 100, 100: the middle four, 87.5.
    assert erp.startswith("| erp-bpnn | 3 | 50 | 100 | 75.0 ± 25.0 | 87.5 [")
    # 3 iterations of a 4 x 500-step training rollout in 8,000 steps (the last evaluated b too): 75%.
    # The wall time over the seeds that have one, and how many those are.
    assert erp.endswith("| 1.0 (2 of 3 seeds) | 75 |")
    assert "| mtppo | 1 | 0 | 50 | 25.0 ± n/a | 25.0 [25.0, 25.0] | 1.0 | 100 |" in text
    # Every pair compared: P(erp-bpnn > mtppo) from the run x task scores; no shared seed but 0.
    assert "| erp-bpnn |  | " in text and "(n=1)" in text
    # MTPPO is a reference arm: no planned comparison involves it, so the family is empty here.
    assert "Planned comparisons" not in text
    assert (tmp_path / "fig_metaworld_success.png").is_file()
    rows = [
        {"timesteps": 2000.0, "a/success_rate": 0.0, "b/success_rate": None},
        {"timesteps": 4000.0, "a/success_rate": None, "b/success_rate": 0.5},
        {"timesteps": 6000.0, "a/success_rate": 1.0, "b/success_rate": None},
    ]
    x, y = success_curves(rows, ["a", "b"])
    assert x.tolist() == [4000.0, 6000.0] and y.tolist() == [0.25, 0.75]


def test_report_of_sampled_actions_or_each_goal_reads_their_own_evaluations(tmp_path):
    import json

    from sb3_erp.experiments.metaworld_report import write_metaworld_report

    for seed, (mean_action, sampled, each_goal) in enumerate([(0.2, 0.6, 0.1), (0.4, 0.8, 0.3)]):
        run = tmp_path / "runs" / "random-mlp" / f"seed{seed}"
        run.mkdir(parents=True)
        (run / "STATUS").write_text("finished\n")
        (run / "config.yml").write_text("envs: [CartPole-v1]\nn_envs: 4\nn_steps: 500\npolicy: SharedMlpPolicy\n")
        (run / "metrics.csv").write_text("iteration,episodes,timesteps,phase,task,a/success_rate\n1,4,2000,main,all,0.5\n")
        for name, rate in (
            ("metaworld_eval.json", mean_action),
            ("metaworld_eval_sampled.json", sampled),
            ("metaworld_eval_each_goal.json", each_goal),
        ):
            (run / name).write_text(json.dumps({"success": {"a": rate}, "mean_success": rate, "timesteps": 2000}))
    text = write_metaworld_report(tmp_path / "runs", tmp_path / "out", evaluate=False, bootstrap_reps=200, actions="sampled")
    assert "actions sampled from the policy" in text.splitlines()[0]
    assert "| random-mlp | 2 | 70 | 70.0 ± 14.1 |" in text
    assert (tmp_path / "out" / "metaworld_sampled.md").read_text() == text and not (tmp_path / "out" / "metaworld.md").exists()
    assert "| random-mlp | 2 | 30 | 30.0 ± 14.1 |" in write_metaworld_report(
        tmp_path / "runs", tmp_path / "out", evaluate=False, bootstrap_reps=200
    )
    with pytest.raises(ReportError, match="actions must be one of"):
        write_metaworld_report(tmp_path / "runs", evaluate=False, actions="greedy")
    text = write_metaworld_report(tmp_path / "runs", tmp_path / "out", evaluate=False, bootstrap_reps=200, goals="each")
    assert "one episode per goal" in text.splitlines()[0] and "| random-mlp | 2 | 20 | 20.0 ± 14.1 |" in text
    assert (tmp_path / "out" / "metaworld_each_goal.md").read_text() == text
    with pytest.raises(ReportError, match=r"no finished, evaluated runs .* metaworld_eval_sampled_each_goal\.json"):
        write_metaworld_report(tmp_path / "runs", evaluate=False, actions="sampled", goals="each")
    with pytest.raises(ReportError, match="goals must be one of"):
        write_metaworld_report(tmp_path / "runs", evaluate=False, goals="all")


def test_report_of_a_run_inside_its_jumpstart_and_bad_episode_counts(tmp_path, capsys):
    """A run that never left its jumpstart made no choice: its row says so instead of nan; an
    episode count below one is one line from the command line, not a traceback."""
    import json

    from sb3_erp.experiments.cli import main
    from sb3_erp.experiments.metaworld_report import write_metaworld_report

    run = tmp_path / "erp-bpnn" / "seed0"
    run.mkdir(parents=True)
    (run / "STATUS").write_text("finished\n")
    (run / "config.yml").write_text("envs: [CartPole-v1]\nn_envs: 4\nn_steps: 500\nbatch_size: 250\npolicy: BPNNPolicy\n")
    (run / "metrics.csv").write_text(
        "iteration,episodes,timesteps,phase,task,a/return,a/erp,b/return,b/erp\n"
        "1,4,2000,jumpstart,a,1,,,\n2,8,4000,jumpstart,b,,,1,\n"
    )
    (run / "metaworld_eval.json").write_text(
        json.dumps({"success": {"a": 0.0, "b": 1.0}, "mean_success": 0.5, "timesteps": 4000, "wall_time_s": 6.0})
    )
    text = write_metaworld_report(tmp_path, evaluate=False, bootstrap_reps=100)
    assert "| erp-bpnn | every task | none: its runs ended inside the jumpstart | n/a | n/a |" in text
    assert "nan" not in text
    assert main(["metaworld", str(tmp_path), "--episodes", "0", "--no-evaluate"]) == 2
    assert "episodes per task must be at least 1, got 0" in capsys.readouterr().err
    empty = tmp_path / "none"
    empty.mkdir()
    assert main(["metaworld", str(empty), "--no-evaluate"]) == 2
    assert "no finished, evaluated runs under" in capsys.readouterr().err


def test_steps_to_success_from_the_evaluations_every_task_shares():
    """Only iterations that recorded every task's success count (a trained task's own rollout alone
    does not), and the first crossing of the mean over tasks is the step count reported."""
    from sb3_erp.experiments.time_to_success import evaluation_points, steps_to

    rows = [
        {"timesteps": 1000.0, "a/success_rate": 1.0, "b/success_rate": None},  # a trained alone: no evaluation
        {"timesteps": 3000.0, "a/success_rate": 0.4, "b/success_rate": 0.4},
        {"timesteps": 5000.0, "a/success_rate": 0.9, "b/success_rate": 0.7},
        {"timesteps": 6000.0, "a/success_rate": None, "b/success_rate": 1.0},
    ]
    x, y = evaluation_points(rows, ["a", "b"])
    assert x.tolist() == [3000.0, 5000.0] and y.tolist() == pytest.approx([0.4, 0.8])
    assert steps_to(rows, ["a", "b"], 0.5) == 5000.0 and steps_to(rows, ["a", "b"], 0.8) == 5000.0
    assert steps_to(rows, ["a", "b"], 0.9) is None  # 1.0 at 6,000 is b's alone


def test_report_of_a_named_pair_with_steps_to_success(tmp_path):
    """``pairs`` makes the planned family: mean success, task by task and steps to 50% / 80% on
    the shared seeds; a run that never reaches a threshold counts at its last step."""
    import json

    from sb3_erp.experiments.cli import main

    # Evaluations at 2M, 4M, 6M steps; "sched" reaches each threshold one evaluation earlier.
    curves = {
        "sched": [(0.6, 0.9, 0.9), (0.6, 0.9, 0.9), (0.3, 0.6, 0.9)],
        "uniform": [(0.3, 0.6, 0.9), (0.3, 0.6, 0.9), (0.1, 0.3, 0.6)],  # seed 2 never reaches 80%
    }
    for method, seeds in curves.items():
        for seed, curve in enumerate(seeds):
            run = tmp_path / method / f"seed{seed}"
            run.mkdir(parents=True)
            (run / "STATUS").write_text("finished\n")
            (run / "config.yml").write_text("envs: [CartPole-v1]\nn_envs: 1\nn_steps: 1000\npolicy: BPNNPolicy\n")
            lines = ["iteration,episodes,timesteps,phase,task,a/success_rate,b/success_rate"]
            for i, rate in enumerate(curve):
                lines.append(f"{2 * i + 1},1,{2_000_000 * i + 1_000_000},main,a,{rate},")  # a trained: no evaluation
                lines.append(f"{2 * i + 2},2,{2_000_000 * i + 2_000_000},main,a,{rate},{rate}")
            (run / "metrics.csv").write_text("\n".join(lines) + "\n")
            final = curve[-1]
            (run / "metaworld_eval.json").write_text(
                json.dumps({"success": {"a": final, "b": final}, "mean_success": final, "timesteps": 6000})
            )
    assert main(["metaworld", str(tmp_path), "--no-evaluate", "--bootstrap-reps", "100", "--pair", "sched", "uniform"]) == 0
    text = (tmp_path / "metaworld.md").read_text()
    assert "| sched against uniform | sched - uniform | 3 | +10.0 |" in text  # 90, 90, 90 against 90, 90, 60
    # sched: 50% at 2M, 2M, 4M, 80% at 4M, 4M, 6M; uniform: 50% at 4M, 4M, 6M, 80% at 6M, 6M, never.
    assert "| sched | 3 | 3 | 2.00 | 3 of 3 | 2.67 | 2.00 | 3 of 3 | 4.67 | 4.00 |" in text
    assert "| uniform | 3 | 3 | 2.00 | 3 of 3 | 4.67 | 4.00 | 2 of 3 | 6.00 | 6.00 |" in text
    # Paired: -2, -2, -2 (the smallest p of 3 pairs); 80%: -2, -2 and 0 (uniform's seed 2 counted at its last 6M).
    assert "| sched against uniform | sched - uniform | 50% | 3 | -2.00 | 0.250 | 3/0 | 0 |" in text
    assert "| sched against uniform | sched - uniform | 80% | 3 | -1.33 | 0.500 | 2/0 | 1 |" in text
    # Without pairs, the study's questions: neither arm is in them.
    assert main(["metaworld", str(tmp_path), "--no-evaluate", "--bootstrap-reps", "100"]) == 0
    assert "Planned comparisons" not in (tmp_path / "metaworld.md").read_text()
