"""MetaWorldVecEnv: metaworld's own results, bit for bit, and exact resume.

Each task is stepped side by side with metaworld's own envs (``fast=False``) from the same
seeds and actions: observations, rewards, dones and every info entry must be equal, not close.
The quaternion conversion is checked against scipy on its own. Needs metaworld (CI runs these
in its Meta-World environment); the quaternion test runs wherever scipy is.
"""

import importlib
import pickle
import warnings

import numpy as np
import pytest

from sb3_erp import MultiTaskPPO, ScriptedTaskCallback
from sb3_erp.envs import metaworld as mw
from sb3_erp.envs.metaworld_equivalents import quat_from_matrix

needs_metaworld = pytest.mark.skipif(not mw.available(), reason='needs metaworld: pip install "sb3-erp[metaworld]"')
MT10 = [
    "reach-v3",
    "push-v3",
    "pick-place-v3",
    "door-open-v3",
    "drawer-open-v3",
    "drawer-close-v3",
    "button-press-topdown-v3",
    "peg-insert-side-v3",
    "window-open-v3",
    "window-close-v3",
]
#: Other MT50 tasks: contacts read by the reward (coffee-push, stick-pull, sweep-into), two
#: objects (assembly, stick-push), joints (dial-turn, faucet-open, lever-pull), throws (basketball).
MT50_SAMPLE = [
    *("coffee-push-v3", "stick-pull-v3", "sweep-into-v3", "assembly-v3", "stick-push-v3"),
    *("dial-turn-v3", "faucet-open-v3", "lever-pull-v3", "basketball-v3"),
]


def test_quaternion_is_scipys_to_the_bit():
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    rng = np.random.default_rng(0)
    matrices = list(rotation.random(3000, random_state=1).as_matrix())
    # Near the branches of the algorithm: the identity, half turns about each axis, near-ties.
    for q in [[0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0.5, 0.5, 0.5, 0.5], [1e-9, 0, 0, 1]]:
        matrices.append(rotation.from_quat(q).as_matrix())
    for _ in range(1000):
        q = rng.normal(size=4) * rng.choice([1e-6, 1.0], size=4)
        matrices.append(rotation.from_quat(q).as_matrix())
    for m in matrices:
        np.testing.assert_array_equal(quat_from_matrix(m), rotation.from_matrix(m).as_quat())
    assert quat_from_matrix(np.diag([1.0, 1.0, 1.001])) is None  # scipy would orthogonalise it
    assert quat_from_matrix(np.diag([1.0, -1.0, 1.0])) is None  # and reject this


def test_row_norms_are_numpys_to_the_bit():
    from sb3_erp.envs.metaworld_batched import row_norms

    rng = np.random.default_rng(0)
    rows = rng.normal(size=(20000, 3)) * rng.choice([1e-9, 1.0, 1e4], size=(20000, 1))
    rows[:3] = [[0.0, 0.0, 0.0], [-0.0, 1e-300, 0.0], [np.inf, 1.0, 0.0]]
    np.testing.assert_array_equal(row_norms(rows), [np.linalg.norm(row) for row in rows])


@needs_metaworld
@pytest.mark.parametrize("sigmoid", ["long_tail", "gaussian"])
def test_batched_tolerances_are_metaworlds(sigmoid):
    """Values and types of metaworld's ``tolerance`` on each number: inside the bounds, on them,
    either side, a zero margin, NaN."""
    from metaworld.utils import reward_utils

    from sb3_erp.envs.metaworld_rewards import tolerances

    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-0.2, 1.0, 5000), [0.0, -0.0, 0.01, 0.05, np.nan]])
    margins = rng.uniform(0.0, 0.6, len(x))
    margins[::9] = 0.0
    for lower, upper in ((0, 0.01), (0, 0.05), (0, np.full(len(x), 0.02)), (0.015, 0.05)):
        got = tolerances(x, (lower, upper), margins, sigmoid)
        uppers = np.broadcast_to(upper, x.shape)
        want = [
            reward_utils.tolerance(v, bounds=(lower, float(u)), margin=float(m), sigmoid=sigmoid)
            for v, u, m in zip(x.tolist(), uppers, margins)
        ]
        assert [type(v) for v in got] == [type(v) for v in want]
        np.testing.assert_array_equal(got, want)


@needs_metaworld
@pytest.mark.parametrize("name", MT10)
def test_every_mt10_task_has_a_batched_reward(name):
    """Every MT10 task's reward and object rows are batched over the copies (test_equal_to_metaworld
    then compares them with metaworld's own env)."""
    venv = mw.make_metaworld_tasks([name], n_envs=2, seed=0)[0]
    assert venv._copies_step.reward is not None
    assert venv._copies_step.objects is not None


@needs_metaworld
def test_batched_reward_leaves_what_it_does_not_cover_to_each_copy():
    """A negative margin, on which metaworld's tolerance raises: the batched step raises the
    same error, from the copy's own reward code; version v1 rewards are each copy's own."""
    name = "button-press-topdown-v3"
    errors = []
    for fast in (False, True):
        venv = mw.make_metaworld_tasks([name], n_envs=2, seed=0, fast=fast)[0]
        venv.reset()
        env = venv.envs[1].unwrapped if not fast else venv.envs[1]
        env._obj_to_target_init = -1.0
        with pytest.raises(ValueError) as error:
            venv.step(np.zeros((2, 4), np.float32))
        errors.append(str(error.value))
    assert errors[0] == errors[1] and "margin" in errors[0]
    ref = mw.make_metaworld_tasks([name], n_envs=2, seed=5, fast=False, reward_function_version="v1")[0]
    fast = mw.make_metaworld_tasks([name], n_envs=2, seed=5, reward_function_version="v1")[0]
    assert fast._copies_step.reward is None
    np.testing.assert_array_equal(fast.reset(), ref.reset())
    for t, actions in enumerate(np.random.default_rng(5).uniform(-1, 1, (200, 2, 4)).astype(np.float32)):
        _assert_same_step(ref.step(actions), fast.step(actions), f"v1, step {t}")


@needs_metaworld
def test_where_dot_does_not_sum_in_order_norms_go_through_it(monkeypatch):
    """On a BLAS whose dot fuses or reorders, the observations' norms go through dot and the
    rewards are each copy's own: still metaworld's results."""
    from sb3_erp.envs import metaworld_batched, metaworld_rewards

    monkeypatch.setattr(metaworld_batched, "dot_sums_in_order", lambda: False)
    monkeypatch.setattr(metaworld_rewards, "dot_sums_in_order", lambda: False)
    rows = np.random.default_rng(2).normal(size=(100, 3))
    np.testing.assert_array_equal(metaworld_batched.row_norms(rows), [np.linalg.norm(row) for row in rows])
    name = "drawer-open-v3"
    ref = mw.make_metaworld_tasks([name], n_envs=2, seed=8, fast=False)[0]
    fast = mw.make_metaworld_tasks([name], n_envs=2, seed=8)[0]
    assert fast._copies_step.reward is None
    np.testing.assert_array_equal(fast.reset(), ref.reset())
    for t, actions in enumerate(np.random.default_rng(8).uniform(-1, 1, (200, 2, 4)).astype(np.float32)):
        _assert_same_step(ref.step(actions), fast.step(actions), f"step {t}")


def _expert_actions(name: str, n: int, rng: np.random.Generator):
    """Metaworld's scripted policy, noised, sometimes replaced by actions out of bounds: episodes
    that grasp, succeed and fail."""
    from metaworld.policies import ENV_POLICY_MAP

    expert = ENV_POLICY_MAP[name]()

    def act(obs: np.ndarray) -> np.ndarray:
        actions = np.stack([expert.get_action(o) for o in obs]) + rng.normal(0, 0.3, (n, 4))
        wild = rng.random(n) < 0.2
        actions[wild] = rng.uniform(-1.5, 1.5, (int(wild.sum()), 4))
        return actions.astype(np.float32)

    return act


def _assert_same_step(ref, fast, where):
    (o1, r1, d1, i1), (o2, r2, d2, i2) = ref, fast
    np.testing.assert_array_equal(o2, o1, err_msg=where)
    np.testing.assert_array_equal(r2, r1, err_msg=where)
    np.testing.assert_array_equal(d2, d1, err_msg=where)
    for a, b in zip(i1, i2):
        a, b = dict(a), dict(b)
        if "terminal_observation" in a:
            np.testing.assert_array_equal(b.pop("terminal_observation"), a.pop("terminal_observation"), err_msg=where)
        if "episode" in a:
            ea, eb = a.pop("episode"), b.pop("episode")
            assert (eb["r"], eb["l"]) == (ea["r"], ea["l"]), where  # "t" is wall time
        assert b == a, where
        assert {k: type(v) for k, v in b.items()} == {k: type(v) for k, v in a.items()}, where


@needs_metaworld
@pytest.mark.parametrize("name", MT10 + MT50_SAMPLE)
def test_equal_to_metaworld(name):
    """1,000 steps of 3 copies (3,000 steps, 6 episodes, resets with new goals), two seeds' worth
    of copies: every observation, reward, done and info entry equal to metaworld's own env."""
    n = 3
    seed = 11 + sum(map(ord, name))
    ref = mw.make_metaworld_tasks([name], n_envs=n, seed=seed, fast=False)[0]
    fast = mw.make_metaworld_tasks([name], n_envs=n, seed=seed)[0]
    assert type(fast).__name__ == "MetaWorldVecEnv"
    obs = ref.reset()
    np.testing.assert_array_equal(fast.reset(), obs)
    act = _expert_actions(name, n, np.random.default_rng(seed))
    successes = 0
    for t in range(1000):
        actions = act(obs)
        step = ref.step(actions)
        _assert_same_step(step, fast.step(actions), f"{name}, step {t}")
        obs = step[0]
        successes += sum(info.get("is_success", 0.0) for info in step[3])
    if name in ("reach-v3", "drawer-close-v3", "button-press-topdown-v3"):
        assert successes > 0  # the comparison covered successful episodes too


@needs_metaworld
@pytest.mark.parametrize("name", MT10)
def test_the_scripted_policy_solves_every_mt10_task_on_both_envs(name):
    """Metaworld's scripted policy, unnoised: one episode in each of 5 copies succeeds, with the
    same returns on either env. A task no learner here solves (drawer-open, peg-insert-side) is
    then the learners', not the env's."""
    from metaworld.policies import ENV_POLICY_MAP

    expert = ENV_POLICY_MAP[name]()
    outcomes = []
    for fast in (False, True):
        venv = mw.make_metaworld_tasks([name], n_envs=5, seed=3, fast=fast)[0]
        obs, done = venv.reset(), np.zeros(5, dtype=bool)
        while not done.all():
            obs, _, dones, infos = venv.step(np.stack([expert.get_action(o) for o in obs]).astype(np.float32))
            done |= dones
        outcomes.append([(info["is_success"], info["episode"]["r"]) for info in infos])
        venv.close()
    assert outcomes[0] == outcomes[1]
    assert all(success for success, _ in outcomes[0])


def _all_tasks():
    return mw.task_names("MT50") if mw.available() else []


@pytest.mark.slow
@needs_metaworld
@pytest.mark.parametrize("name", _all_tasks())
def test_every_mt50_task_equal_to_metaworld(name):
    """Every MT50 task, 2 copies for 520 steps (a reset each) with uniform random actions."""
    seed = 3 + sum(map(ord, name))
    ref = mw.make_metaworld_tasks([name], n_envs=2, seed=seed, fast=False)[0]
    fast = mw.make_metaworld_tasks([name], n_envs=2, seed=seed)[0]
    assert type(fast).__name__ == "MetaWorldVecEnv"
    np.testing.assert_array_equal(fast.reset(), ref.reset())
    rng = np.random.default_rng(seed)
    for t in range(520):
        actions = rng.uniform(-1.2, 1.2, (2, 4)).astype(np.float32)
        _assert_same_step(ref.step(actions), fast.step(actions), f"{name}, step {t}")


@needs_metaworld
@pytest.mark.parametrize("name", _all_tasks())
def test_every_mt50_task_resets_as_metaworld(name):
    """Every MT50 task, 2 copies reset 8 times with 15 random steps after each: the resets (whose
    first reset_model skips the hand's settling physics) give metaworld's goals, observations and
    the rewards that read what the reset stored."""
    seed = 7 + sum(map(ord, name))
    ref = mw.make_metaworld_tasks([name], n_envs=2, seed=seed, fast=False)[0]
    fast = mw.make_metaworld_tasks([name], n_envs=2, seed=seed)[0]
    rng = np.random.default_rng(seed)
    for k in range(8):
        np.testing.assert_array_equal(fast.reset(), ref.reset(), err_msg=f"{name}, reset {k}")
        for t in range(15):
            actions = rng.uniform(-1.2, 1.2, (2, 4)).astype(np.float32)
            _assert_same_step(ref.step(actions), fast.step(actions), f"{name}, reset {k}, step {t}")


@needs_metaworld
@pytest.mark.parametrize("name", ["push-v3", "drawer-open-v3"])
def test_state_round_trip_continues_exactly(name):
    """A state saved mid-episode (pickled, as in a checkpoint) and set into a freshly built env
    gives the same steps afterwards as the env that kept running, across a reset."""
    n = 2
    env = mw.make_metaworld_tasks([name], n_envs=n, seed=4)[0]
    obs = env.reset()
    act = _expert_actions(name, n, np.random.default_rng(0))
    for _ in range(300):
        obs = env.step(act(obs))[0]
    state = pickle.loads(pickle.dumps(env.get_state()))
    actions = [act(obs) for _ in range(400)]  # through the end of the episode at step 500
    kept = [env.step(a) for a in actions]
    other = mw.make_metaworld_tasks([name], n_envs=n, seed=99)[0]
    other.reset()
    other.set_state(state)
    for t, (a, step) in enumerate(zip(actions, kept)):
        _assert_same_step(step, other.step(a), f"step {t} after the restore")
    with pytest.raises(ValueError, match="different task or number of envs"):
        mw.make_metaworld_tasks([name], n_envs=3, seed=4)[0].set_state(state)


@needs_metaworld
def test_training_history_is_the_same_with_either_env():
    """A short MultiTaskPPO run (jumpstart, evaluations, task switches) gives the same history
    and parameters on MetaWorldVecEnv as on metaworld's own envs."""
    tasks = ["reach-v3", "window-close-v3"]
    results = []
    for fast in (False, True):
        envs = mw.make_metaworld_tasks(tasks, n_envs=2, seed=0, fast=fast)
        model = MultiTaskPPO(
            "BPNNPolicy",
            envs,
            jumpstart_iterations=1,
            n_steps=250,
            batch_size=250,
            n_epochs=2,
            policy_kwargs=dict(net_arch=[16, 16]),
            seed=0,
        )
        model.learn(6_000, callback=[ScriptedTaskCallback([1, 0, 1])])
        results.append((model.history, [p.detach().clone() for p in model.policy.parameters()]))
    (history_ref, params_ref), (history_fast, params_fast) = results
    assert len(history_ref) == len(history_fast) >= 5
    for a, b in zip(history_ref, history_fast):
        assert dict(a) == dict(b)
    for a, b in zip(params_ref, params_fast):
        assert bool((a == b).all())


@needs_metaworld
def test_fast_env_under_rl_zoo3s_time_limit(monkeypatch):
    """Importing rl_zoo3 swaps gymnasium's TimeLimit for its PatchedTimeLimit, which metaworld then
    builds: the fast env is still the one built, and steps as metaworld's own through truncations."""
    import gymnasium

    for module in (gymnasium.wrappers, gymnasium.wrappers.common, gymnasium.envs.registration):
        monkeypatch.setattr(module, "TimeLimit", getattr(module, "TimeLimit", None), raising=False)
    patches = importlib.reload(importlib.import_module("rl_zoo3.gym_patches"))
    assert gymnasium.wrappers.TimeLimit is patches.PatchedTimeLimit
    ref = mw.make_metaworld_tasks(["reach-v3"], n_envs=2, seed=3, fast=False, max_episode_steps=30)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a fallback to metaworld's own envs warns
        fast = mw.make_metaworld_tasks(["reach-v3"], n_envs=2, seed=3, max_episode_steps=30)[0]
    assert type(fast).__name__ == "MetaWorldVecEnv"
    obs = ref.reset()
    np.testing.assert_array_equal(fast.reset(), obs)
    act = _expert_actions("reach-v3", 2, np.random.default_rng(3))
    truncations = 0
    for t in range(75):
        actions = act(obs)
        step = ref.step(actions)
        _assert_same_step(step, fast.step(actions), f"step {t}")
        obs = step[0]
        truncations += sum(info.get("TimeLimit.truncated", False) for info in step[3])
    assert truncations == 4  # two episodes' ends in each copy


@needs_metaworld
def test_options_metaworld_envs_and_fallbacks():
    venv = mw.make_metaworld_tasks(["reach-v3"], n_envs=2, seed=0, fast=False)[0]
    assert type(venv).__name__ == "FastDummyVecEnv"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        venv = mw.make_metaworld_tasks(["reach-v3"], n_envs=1, seed=0, render_mode="rgb_array")[0]
    assert type(venv).__name__ == "FastDummyVecEnv"
    assert any("render_mode" in str(w.message) for w in caught)
    fast = mw.make_metaworld_tasks(["reach-v3"], n_envs=2, seed=0)[0]
    assert fast.get_attr("spec")[0].kwargs["env_name"] == "reach-v3"
    with pytest.raises(ValueError, match="expected actions of shape"):
        fast.reset()
        fast.step(np.zeros((2, 3), dtype=np.float32))


@needs_metaworld
def test_checkpoint_of_a_metaworld_run_continues_exactly(tmp_path):
    """A run continued from a checkpoint taken mid-episode (250-step rollouts of 500-step
    episodes) gives the uninterrupted run: the envs' states travel in the checkpoint."""
    from sb3_erp import MultiTaskCallback

    class StopAfter(MultiTaskCallback):
        def __init__(self, iterations: int) -> None:
            super().__init__()
            self.iterations = iterations

        def _on_iteration_end(self, record) -> bool:
            return record["iteration"] < self.iterations

    tasks = ["drawer-close-v3", "push-v3"]

    def callbacks(stop):
        return [ScriptedTaskCallback([1, 0, 1, 1]), StopAfter(stop)]

    def model(envs):
        kwargs = dict(jumpstart_iterations=1, n_steps=250, batch_size=250, n_epochs=1, seed=0)
        return MultiTaskPPO("BPNNPolicy", envs, policy_kwargs=dict(net_arch=[8, 8]), **kwargs)

    full = model(mw.make_metaworld_tasks(tasks, n_envs=2, seed=0))
    full.learn(10**9, callback=callbacks(3))
    full.save_checkpoint(tmp_path / "ckpt")
    full.learn(10**9, callback=callbacks(6), reset_num_timesteps=False)
    resumed = MultiTaskPPO.load_checkpoint(tmp_path / "ckpt", envs=mw.make_metaworld_tasks(tasks, n_envs=2, seed=7))
    resumed.learn(10**9, callback=callbacks(6), reset_num_timesteps=False)
    assert len(full.history) == 6 and resumed.history == full.history


@needs_metaworld
@pytest.mark.parametrize("name", ["door-open-v3", "hammer-v3", "box-close-v3"])
def test_static_reward_helpers_called_by_class_name_are_the_fast_ones(name, monkeypatch):
    # compute_reward calls e.g. SawyerDoorEnvV3._reward_pos(...) by the class's name: that call
    # must reach the rebound copy, so metaworld's own tolerance is never called for a scalar.
    from metaworld.utils import reward_utils

    from sb3_erp.envs.metaworld_equivalents import replacements

    replacements()  # made before the patch: the fast tolerance's own fallback is not counted
    calls = []
    original = reward_utils.tolerance
    monkeypatch.setattr(reward_utils, "tolerance", lambda *a, **k: calls.append(a) or original(*a, **k))
    venv = mw.make_metaworld_tasks([name], n_envs=2, seed=0)[0]
    venv.reset()
    for action in np.random.default_rng(0).uniform(-1, 1, (20, 2, 4)).astype(np.float32):
        venv.step(action)
    assert calls == []


@needs_metaworld
def test_bench_envs_times_both_sides_and_the_physics():
    from sb3_erp.experiments.bench_envs import env_speeds, format_speeds

    (row,) = env_speeds(["reach-v3"], n_envs=2, steps=20, rounds=2)
    assert row["task"] == "reach-v3"
    assert min(row["metaworld_us"], row["fast_us"], row["physics_us"], row["physics_forward_us"]) > 0
    assert row["speedup"] == pytest.approx(row["metaworld_us"] / row["fast_us"], abs=0.01)
    # The no-Python bound: metaworld's time over the physics floor, which the fast env cannot beat.
    # (The row's ratios are of the unrounded times: within rounding of the rounded ones.)
    assert row["floor_us"] > row["physics_forward_us"]
    assert row["speedup_bound"] == pytest.approx(row["metaworld_us"] / row["floor_us"], abs=0.01)
    assert "| reach-v3 |" in format_speeds([row])
