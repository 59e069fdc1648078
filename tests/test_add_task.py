"""Adding a task to a trained model: nothing old changes, the new task trains, the grown model
saves, loads and resumes exactly."""

import warnings

import numpy as np
import pytest
import torch as th

from sb3_erp import MTPPO, MultiTaskCallback, MultiTaskPPO, ScriptedTaskCallback
from sb3_erp.envs import make_reacher_tasks, make_task_vec_env

SMALL = dict(n_steps=50, batch_size=50, n_epochs=2, policy_kwargs=dict(net_arch=[8, 8]))


class StopAfter(MultiTaskCallback):
    def __init__(self, iterations):
        super().__init__()
        self.iterations = iterations

    def _on_iteration_end(self, record):
        return record["iteration"] < self.iterations


def trained(policy="BPNNPolicy", dofs=(2, 3), iterations=6, seed=0):
    model = MultiTaskPPO(
        policy, make_reacher_tasks(n_envs=2, seed=seed, dofs=list(dofs)), jumpstart_iterations=2, seed=seed, **SMALL
    )
    model.learn(10**9, callback=[ScriptedTaskCallback([0, 1]), StopAfter(iterations)])
    return model


def outputs(model, tasks, obs):
    """Each task's mean action and value on ``obs``, as tensors."""
    result = []
    for task in tasks:
        x = model.policy.obs_to_tensor(model.task_normalization(task).normalize_obs(obs))[0]
        with th.no_grad():
            dist = model.policy.get_distribution(x, task=task)
            result.append((dist.distribution.mean.clone(), model.policy.predict_values(x, task=task).clone()))
    return result


def snapshot(model, tasks):
    """Every tensor that trains with ``tasks`` and its Adam state."""
    policy = model.policy
    out = {}
    for task in tasks:
        for i, p in enumerate(policy.trainable_parameters(task)):
            state = policy.optimizer.state.get(p, {})
            out[(task, i)] = (p.detach().clone(), {k: v.clone() for k, v in state.items() if th.is_tensor(v)})
    return out


def assert_same(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert th.equal(a[key][0], b[key][0]), key
        assert a[key][1].keys() == b[key][1].keys(), key
        for name in a[key][1]:
            assert th.equal(a[key][1][name], b[key][1][name]), (key, name)


@pytest.mark.parametrize("policy", ["BPNNPolicy", "IndependentMlpPolicy"])
@pytest.mark.parametrize("backward", [False, True])
def test_adding_a_task_leaves_every_old_task_bit_identical(policy, backward):
    model = trained(policy)
    obs = make_reacher_tasks(n_envs=5, seed=9, dofs=[2])[0].reset()
    before, predicted = outputs(model, [0, 1], obs), [model.predict(obs, task=k, deterministic=True)[0] for k in (0, 1)]
    index = model.add_task(make_reacher_tasks(n_envs=2, seed=5, dofs=[4])[0], name="four", backward_transfer=backward)
    assert index == 2 and model.task_names[-1] == "four" and model.policy.grown
    for (mean_a, value_a), (mean_b, value_b) in zip(before, outputs(model, [0, 1], obs)):
        assert th.equal(mean_a, mean_b) and th.equal(value_a, value_b)
    for k in (0, 1):
        np.testing.assert_array_equal(model.predict(obs, task=k, deterministic=True)[0], predicted[k])
    assert model.predict(obs, task="four", deterministic=True)[0].shape == (5, 4)
    assert all(len(record["return"]) == 3 and record["return"][2] is None for record in model.history)


@pytest.mark.parametrize("policy", ["BPNNPolicy", "IndependentMlpPolicy"])
def test_training_the_new_task_alone_moves_no_old_tensor(policy):
    model = trained(policy)
    old = snapshot(model, [0, 1])
    model.add_task(make_reacher_tasks(n_envs=2, seed=5, dofs=[4])[0], jumpstart_iterations=2, alone=True)
    new_before = snapshot(model, [2])
    model.learn(10**9, callback=[StopAfter(model.iteration + 5)], reset_num_timesteps=False)
    assert [(r["phase"], r["task"]) for r in model.history[-5:]] == [("jumpstart", 2)] * 2 + [("alone", 2)] * 3
    assert_same(old, snapshot(model, [0, 1]))
    moved = snapshot(model, [2])
    assert any(not th.equal(new_before[k][0], moved[k][0]) for k in moved)  # the new task did train
    if policy == "BPNNPolicy":
        module = model.policy.actor.added[0]  # the laterals from the old modules into the new one trained
        assert bool(module.weights[1][:, : 2 * 8].abs().sum() > 0)


def test_backward_laterals_start_at_zero_and_train_only_with_their_old_task():
    model = trained()
    model.add_task(make_reacher_tasks(n_envs=2, seed=5, dofs=[4])[0], backward_transfer=True, jumpstart_iterations=2)
    backs = dict(model.policy.actor.backs)
    assert backs and all(bool((p == 0).all()) for p in backs.values())
    model.learn(10**9, callback=[ScriptedTaskCallback([2] * 9), StopAfter(model.iteration + 3)], reset_num_timesteps=False)
    assert [r["task"] for r in model.history[-3:]] == [2, 2, 2]
    assert all(bool((p == 0).all()) for p in backs.values())  # only task 2 trained so far
    model.learn(10**9, callback=[ScriptedTaskCallback([0] * 9), StopAfter(model.iteration + 2)], reset_num_timesteps=False)
    assert model.history[-1]["task"] == 0  # (the first of the two was requested before)
    into_zero = [p for key, p in model.policy.actor.backs.items() if key.startswith("0_")]
    into_one = [p for key, p in model.policy.actor.backs.items() if key.startswith("1_")]
    assert any(bool(p.abs().sum() > 0) for p in into_zero)  # task 0 trained: its backward laterals moved
    assert all(bool((p == 0).all()) for p in into_one)


def test_without_backward_transfer_no_lateral_reaches_an_old_module():
    model = trained()
    model.add_task(make_reacher_tasks(n_envs=2, seed=5, dofs=[4])[0])
    assert len(model.policy.actor.backs) == 0
    assert model.policy.actor.reads(0) == model.policy.actor.base.reads(0) == [0, 1]
    assert model.policy.actor.reads(2) == [2, 0, 1]


@pytest.mark.parametrize("laterals", [dict(lateral_sources=1), dict(lateral_rank=1)])
def test_subset_and_low_rank_laterals_grow(tmp_path, laterals):
    """The added module's laterals take the network's form (from the one module before it; one
    rank-1 map a layer), the old tasks are untouched, the new one trains, the grown model loads."""
    kwargs = {**SMALL, "policy_kwargs": {**SMALL["policy_kwargs"], **laterals}}
    model = MultiTaskPPO(
        "BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0, dofs=[2, 3, 4]), jumpstart_iterations=1, seed=0, **kwargs
    )
    model.learn(10**9, callback=[ScriptedTaskCallback([0, 1, 2]), StopAfter(5)])
    obs = make_reacher_tasks(n_envs=5, seed=9, dofs=[2])[0].reset()
    before, old = outputs(model, [0, 1, 2], obs), snapshot(model, [0, 1, 2])
    k = model.add_task(make_reacher_tasks(n_envs=2, seed=5, dofs=[3])[0], name="new", jumpstart_iterations=2, alone=True)
    for (mean_a, value_a), (mean_b, value_b) in zip(before, outputs(model, [0, 1, 2], obs)):
        assert th.equal(mean_a, mean_b) and th.equal(value_a, value_b)
    modules = [model.policy.actor.added[0], model.policy.critic.added[0]]
    if "lateral_rank" in laterals:
        assert all(m.downs[1] is not None and m.downs[1].shape[0] == 1 and m.ups[1].shape[1] == 1 for m in modules)
    else:
        assert all(m.sources == [2] for m in modules)
    fresh = [p.detach().clone() for p in model.policy.trainable_parameters(k)]
    model.learn(10**9, callback=[StopAfter(model.iteration + 4)], reset_num_timesteps=False)
    assert_same(old, snapshot(model, [0, 1, 2]))
    assert all(not th.equal(a, b) for a, b in zip(fresh, model.policy.trainable_parameters(k)) if a.abs().sum() > 0)
    for m in modules:
        if "lateral_rank" in laterals:  # the factored laterals trained
            assert bool(m.ups[1].abs().sum() > 0)
        else:  # only the block from module 2 of the layer's four (three earlier modules, its own) moved
            blocks = m.weights[1].detach().split(8, dim=1)
            assert all(bool((b == 0).all()) for b in blocks[:2]) and bool(blocks[2].abs().sum() > 0)
    model.save(tmp_path / "grown.zip")
    loaded = MultiTaskPPO.load(tmp_path / "grown.zip")
    probe = make_reacher_tasks(n_envs=3, seed=4, dofs=[3])[0].reset()
    for task in range(4):
        np.testing.assert_array_equal(
            loaded.predict(probe, task=task, deterministic=True)[0], model.predict(probe, task=task, deterministic=True)[0]
        )


@pytest.mark.parametrize("kind", ["checkpoint", "save"])
def test_a_grown_model_saves_loads_and_resumes_exactly(tmp_path, kind):
    def run(model, until):
        model.learn(10**9, callback=[ScriptedTaskCallback([2, 0, 1, 2]), StopAfter(until)], reset_num_timesteps=False)

    full = trained()
    full.add_task(make_reacher_tasks(n_envs=2, seed=5, dofs=[4])[0], name="four", jumpstart_iterations=1)
    run(full, 9)
    if kind == "checkpoint":
        full.save_checkpoint(tmp_path / "ckpt")
    else:
        full.save(tmp_path / "grown.zip")
    run(full, 13)
    envs = [*make_reacher_tasks(n_envs=2, seed=123, dofs=[2, 3]), make_reacher_tasks(n_envs=2, seed=7, dofs=[4])[0]]
    if kind == "checkpoint":
        resumed = MultiTaskPPO.load_checkpoint(tmp_path / "ckpt", envs=envs)
    else:
        resumed = MultiTaskPPO.load(tmp_path / "grown.zip", envs=envs, restore_envs=True)
    assert resumed.task_names == full.task_names and resumed.task_additions == full.task_additions
    run(resumed, 13)
    assert resumed.history == full.history
    for a, b in zip(resumed.policy.parameters(), full.policy.parameters()):
        assert th.equal(a, b)
    if kind == "save":
        alone = MultiTaskPPO.load(tmp_path / "grown.zip")  # for inference, without envs
        obs = envs[2].reset()
        np.testing.assert_array_equal(
            alone.predict(obs, task="four", deterministic=True)[0],
            MultiTaskPPO.load(tmp_path / "grown.zip", envs=envs).predict(obs, task="four", deterministic=True)[0],
        )


def test_other_spaces_and_errors():
    pendulums = [make_task_vec_env(e, 2, seed=0) for e in ("InvertedPendulum-v5", "InvertedDoublePendulum-v5")]
    model = MultiTaskPPO("BPNNPolicy", pendulums, jumpstart_iterations=1, seed=0, **SMALL)
    model.learn(10**9, callback=[ScriptedTaskCallback([0, 1]), StopAfter(3)])
    # CartPole: 4 observations (padded onto the 9 of the input) and discrete actions.
    k = model.add_task(make_task_vec_env("CartPole-v1", 2, seed=0), jumpstart_iterations=1)
    model.learn(10**9, callback=[ScriptedTaskCallback([k, 0]), StopAfter(model.iteration + 3)], reset_num_timesteps=False)
    assert model.history[-1]["return"][k] is not None
    assert model.predict(np.zeros(4, dtype=np.float32), task="CartPole-v1", deterministic=True)[0] in (0, 1)
    with pytest.raises(ValueError, match="already in the model"):
        model.add_task(make_task_vec_env("CartPole-v1", 2, seed=1))
    # An MTPPO network's input and output are fixed by its task set: it has no add_task.
    assert not hasattr(MTPPO("SharedMlpPolicy", make_reacher_tasks(n_envs=2, seed=0), seed=0, **SMALL), "add_task")
    fresh = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), jumpstart_iterations=2, seed=0, **SMALL)
    with pytest.raises(RuntimeError, match="inside a jumpstart"):
        fresh.add_task(make_reacher_tasks(n_envs=2, seed=1, dofs=[4])[0])


def test_a_new_tasks_rollout_is_checked_against_the_minibatch():
    """A task added with other copies than the first task's: a rollout smaller than a minibatch is
    an error that adds nothing, one the minibatch does not divide gets SB3's warning, for that task."""
    tasks = make_reacher_tasks(n_envs=2, seed=0, dofs=[2, 3])
    model = MultiTaskPPO("BPNNPolicy", tasks, jumpstart_iterations=0, seed=0, n_steps=50, batch_size=100, n_epochs=2)
    small = r"at most a rollout of task 'Reacher4DoF-v0' \(n_steps x n_envs = 50 x 1 = 50\), got 100"
    with pytest.raises(ValueError, match=small):
        model.add_task(make_reacher_tasks(n_envs=1, seed=1, dofs=[4])[0])
    assert model.n_tasks == 2
    short = r"the rollout of task 'Reacher4DoF-v0' \(150 rows\): every epoch ends with a minibatch of 50 after 1 full one"
    with pytest.warns(UserWarning, match=short):
        k = model.add_task(make_reacher_tasks(n_envs=3, seed=1, dofs=[4])[0])
    model.learn(10**9, callback=[ScriptedTaskCallback([k]), StopAfter(2)])
    assert model.history[-1]["return"][k] is not None


def test_larger_observations_grow_the_input(tmp_path):
    """HalfCheetah (17 observations, 6 actions) added to pendulums (4 and 9): the input grows to
    17, the pendulums act exactly as before, the grown model trains, saves and loads."""
    names = ("InvertedPendulum-v5", "InvertedDoublePendulum-v5")
    model = MultiTaskPPO(
        "BPNNPolicy", [make_task_vec_env(e, 2, seed=0) for e in names], jumpstart_iterations=1, seed=0, **SMALL
    )
    model.learn(10**9, callback=[ScriptedTaskCallback([0, 1]), StopAfter(4)])
    probes = [make_task_vec_env(e, 3, seed=4).reset() for e in names]
    before = [model.predict(o, task=k, deterministic=True)[0] for k, o in enumerate(probes)]
    k = model.add_task(make_task_vec_env("HalfCheetah-v5", 2, seed=0), jumpstart_iterations=1)
    assert model.observation_space.shape == (17,) and model.policy.growth["in_dims"] == [9, 17]
    for task, (o, a) in enumerate(zip(probes, before)):
        np.testing.assert_array_equal(model.predict(o, task=task, deterministic=True)[0], a)
    fresh = [p.detach().clone() for p in model.policy.trainable_parameters(k)]
    model.learn(10**9, callback=[ScriptedTaskCallback([k, 0, 1]), StopAfter(model.iteration + 4)], reset_num_timesteps=False)
    assert (model.history[-4]["phase"], model.history[-4]["task"]) == ("jumpstart", k)
    assert any(not th.equal(a, b) for a, b in zip(fresh, model.policy.trainable_parameters(k)))  # it trained
    model.save(tmp_path / "grown.zip")
    loaded = MultiTaskPPO.load(tmp_path / "grown.zip")
    cheetah = make_task_vec_env("HalfCheetah-v5", 3, seed=5).reset()
    for task, o in [(0, probes[0]), (1, probes[1]), (k, cheetah)]:
        np.testing.assert_array_equal(
            loaded.predict(o, task=task, deterministic=True)[0], model.predict(o, task=task, deterministic=True)[0]
        )


def test_train_grows_a_run_recorded_in_its_folder(tmp_path):
    """`sb3-erp train --resume DIR --add-task ID`: the task is added, the config records it, the
    metrics gain its columns (blank before), and a second resume keeps every task."""
    import yaml

    from sb3_erp.experiments.cli import main
    from sb3_erp.experiments.config import DEFAULT_CONFIG, read_run_config
    from sb3_erp.experiments.run_folder import CONFIG, METRICS

    base = yaml.safe_load(DEFAULT_CONFIG.read_text())["erp-bpnn"]
    tiny = {**base, "envs": ["sb3_erp/Reacher2DoF-v0"], "n_envs": 2, "n_steps": 50, "batch_size": 50, "n_epochs": 1}
    tiny.update(jumpstart_iterations=5, n_episodes=28, policy_kwargs="dict(net_arch=[4, 4])")
    config = tmp_path / "one.yml"
    config.write_text(yaml.safe_dump({"erp-bpnn": tiny}))
    out = tmp_path / "run"
    assert main(["train", "--config", str(config), "--out", str(out), "--no-progress"]) == 0
    rows = (out / METRICS).read_text().splitlines()
    assert (
        main(["train", "--resume", str(out), "--add-task", "sb3_erp/Reacher3DoF-v0", "--episodes", "60", "--no-progress"]) == 0
    )
    assert read_run_config(out / CONFIG).added_envs == ["sb3_erp/Reacher3DoF-v0"]
    grown = (out / METRICS).read_text().splitlines()
    header = grown[0].split(",")
    assert "Reacher3DoF-v0/return" in header and len(grown) > len(rows)
    column = header.index("Reacher3DoF-v0/return")
    assert all(line.split(",")[column] == "" for line in grown[1 : len(rows)])  # before the addition
    phases = [line.split(",")[header.index("phase")] for line in grown[len(rows) :]]
    tasks = [line.split(",")[header.index("task")] for line in grown[len(rows) :]]
    assert phases[:5] == ["jumpstart"] * 5 and set(tasks[:5]) == {"Reacher3DoF-v0"}
    assert main(["train", "--resume", str(out), "--episodes", "80", "--no-progress"]) == 0
    assert (out / METRICS).read_text().splitlines()[0].split(",") == header
    other = ["train", "--config", str(config), "--out", str(tmp_path / "other"), "--add-task", "sb3_erp/Reacher3DoF-v0"]
    assert main(other) != 0 and not (tmp_path / "other").exists()  # --add-task grows an existing run only


def test_adding_a_task_says_it_turns_batched_evaluation_off():
    """A grown network runs SB3's own rollouts, so a side-by-side evaluation asked for is off from
    then on, and the call says so instead of changing it quietly."""
    model = MultiTaskPPO(
        "BPNNPolicy",
        make_reacher_tasks(n_envs=2, seed=0, dofs=(2, 3)),
        jumpstart_iterations=1,
        batched_evaluation=True,
        seed=0,
        **SMALL,
    )
    model.learn(10**9, callback=[ScriptedTaskCallback([0]), StopAfter(3)])
    with pytest.warns(UserWarning, match="turns batched_evaluation off"):
        model.add_task(make_reacher_tasks(n_envs=2, seed=1, dofs=[4])[0])
    assert not model.batched_evaluation
    plain = MultiTaskPPO(
        "BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0, dofs=(2, 3)), jumpstart_iterations=1, seed=0, **SMALL
    )
    plain.learn(10**9, callback=[ScriptedTaskCallback([0]), StopAfter(3)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plain.add_task(make_reacher_tasks(n_envs=2, seed=1, dofs=[4])[0])


def test_the_task_set_holds_every_task_and_saves_under_the_model_attributes(tmp_path):
    """``model.tasks`` is the one place of a task's names, spaces, envs and state: the model's task
    attributes read it (and cannot be set past it), an added task with larger observations grows
    every task's input there, and a saved file holds it under the attributes files have always had."""
    from stable_baselines3.common.save_util import load_from_zip_file

    pendulums = [make_task_vec_env(e, 2, seed=0) for e in ("InvertedPendulum-v5", "InvertedDoublePendulum-v5")]
    model = MultiTaskPPO("BPNNPolicy", pendulums, jumpstart_iterations=1, seed=0, **SMALL)
    model.learn(10**9, callback=[ScriptedTaskCallback([0, 1]), StopAfter(3)])
    with pytest.raises(AttributeError):
        model.task_names = ["x", "y"]
    k = model.add_task(make_task_vec_env("Reacher-v5", 2, seed=0), name="reacher", jumpstart_iterations=1)
    tasks = model.tasks
    assert tasks.names == model.task_names == ["InvertedPendulum-v5", "InvertedDoublePendulum-v5", "reacher"]
    assert model.observation_layout == {"InvertedPendulum-v5": (0, 4), "InvertedDoublePendulum-v5": (0, 9), "reacher": (0, 10)}
    assert model.observation_space.shape == tasks.input_space.shape == (10,)  # the input grew to the reacher's
    for task in range(3):
        slot = model.task_state(task)
        assert slot is tasks.slots[task] and slot.env is tasks.envs[task] and slot.env.observation_space.shape == (10,)
        assert slot.rollout_buffer.observations.shape[-1] == 10
        assert model.task_raw_env(task) is tasks.raw_envs[task]
    assert model.task_state(0).last_obs.shape == (2, 10)  # padded where it stood, not reset
    model.learn(10**9, callback=[ScriptedTaskCallback([k, 0]), StopAfter(model.iteration + 3)], reset_num_timesteps=False)
    assert model.history[-1]["return"][k] is not None
    model.save(tmp_path / "m.zip")
    data, _, _ = load_from_zip_file(tmp_path / "m.zip")
    assert data["task_names"] == model.task_names and data["task_action_spaces"] == model.task_action_spaces
    assert data["task_observation_space"].shape == (10,) and "tasks" not in data
    loaded = MultiTaskPPO.load(tmp_path / "m.zip")
    assert (
        loaded.tasks.names == model.task_names
        and loaded.tasks.envs == []
        and loaded.episode_info_keys == model.episode_info_keys
    )
    obs = make_task_vec_env("Reacher-v5", 1, seed=3).reset()
    np.testing.assert_array_equal(
        loaded.predict(obs, task="reacher", deterministic=True)[0], model.predict(obs, task="reacher", deterministic=True)[0]
    )
