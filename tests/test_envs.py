import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import VecEnv

from sb3_erp.envs import REACHER_LAYOUT, NLinkReacherEnv, PadObservation, make_reacher_tasks, reacher_id, reacher_mjcf


def test_two_link_is_reacher_v5():
    ours, ref = gym.make(reacher_id(2)), gym.make("Reacher-v5")
    assert ours.observation_space.shape == ref.observation_space.shape
    assert ours.action_space == ref.action_space
    rng = np.random.default_rng(0)
    for episode in range(3):
        o1, _ = ours.reset(seed=10 + episode)
        o2, _ = ref.reset(seed=10 + episode)
        np.testing.assert_array_equal(o1, o2)
        for _ in range(50):
            action = rng.uniform(-1, 1, size=2).astype(np.float32)
            s1, s2 = ours.step(action), ref.step(action)
            np.testing.assert_array_equal(s1[0], s2[0])
            assert s1[1:4] == s2[1:4]
            assert s1[4]["reward_dist"] == s2[4]["reward_dist"]
            assert s1[4]["reward_ctrl"] == s2[4]["reward_ctrl"]
        assert s1[3], "the episode is truncated at 50 steps"


@pytest.mark.parametrize("dof", [2, 3, 4])
def test_arm_spaces_reward_and_info(dof):
    env = gym.make(reacher_id(dof))
    assert env.observation_space.shape == (3 * dof + 4,)
    assert env.action_space.shape == (dof,)
    check_env(env.unwrapped, skip_render_check=True)
    gym_check_env(gym.make(reacher_id(dof)).unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    steps = 0
    truncated = False
    while not truncated:
        action = env.action_space.sample()
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        assert not terminated
        dist = np.linalg.norm(info["fingertip"] - info["target"])
        assert info["reward_dist"] == pytest.approx(-dist)
        assert info["reward_ctrl"] == pytest.approx(-np.sum(np.square(action)))
        assert reward == pytest.approx(-dist - np.sum(np.square(action)))
        # The observation's last two entries are fingertip - target, the target sits at 2n..2n+2.
        np.testing.assert_allclose(obs[-2:], info["fingertip"] - info["target"])
        np.testing.assert_allclose(obs[2 * dof : 2 * dof + 2], info["target"])
    assert steps == 50


@pytest.mark.parametrize("dof", [2, 3, 4])
def test_equal_reach_and_goal_distribution(dof):
    env = NLinkReacherEnv(n_links=dof)
    # Stretched out (all joints at zero) the fingertip is at the full reach, the same for every arm.
    env.data.qpos[:] = 0
    mujoco.mj_forward(env.model, env.data)
    assert env.data.body("fingertip").xpos[0] == pytest.approx(0.21)
    goals = []
    for seed in range(200):
        env.reset(seed=seed)
        goals.append(env.goal.copy())
        assert np.all(np.abs(env.data.qpos[:dof]) <= 0.1)
        assert np.all(np.abs(env.data.qvel[:dof]) <= 0.005)
    radii = np.linalg.norm(goals, axis=1)
    assert radii.max() < 0.2 and radii.max() > 0.17


def test_mjcf_two_link_matches_gymnasium_model():
    ours = mujoco.MjModel.from_xml_string(reacher_mjcf(2))
    ref = gym.make("Reacher-v5").unwrapped.model
    for field in (
        "body_pos",
        "body_mass",
        "body_inertia",
        "jnt_range",
        "jnt_limited",
        "dof_armature",
        "dof_damping",
        "actuator_gear",
    ):
        np.testing.assert_array_equal(getattr(ours, field), getattr(ref, field), err_msg=field)


@pytest.mark.parametrize("dof", [3, 4])
def test_extra_arms_are_controllable(dof):
    """Pushing every joint one way moves every joint and the fingertip; the arm is not stuck."""
    env = gym.make(reacher_id(dof))
    env.reset(seed=0)
    start = env.unwrapped.data.qpos[:dof].copy()
    for _ in range(10):
        env.step(np.full(dof, 0.5, dtype=np.float32))
    moved = env.unwrapped.data.qpos[:dof] - start
    assert np.all(moved > 0.05)


def test_padding_puts_segments_at_shared_indices():
    envs = make_reacher_tasks(n_envs=2, seed=0, vectorized=False)
    assert [e.action_space.shape for e in envs] == [(2,), (3,), (4,)]
    for dof, venv in zip((2, 3, 4), envs):
        assert isinstance(venv, VecEnv)
        assert venv.observation_space.shape == (16,)
        assert venv.observation_space == envs[2].observation_space
        obs = venv.reset()
        raw = np.stack([e.unwrapped._get_obs() for e in venv.envs])
        cos, sin, target, qvel, diff = np.split(raw, np.cumsum([dof, dof, 2, dof]), axis=1)
        np.testing.assert_array_equal(obs[:, 0:dof], cos)
        np.testing.assert_array_equal(obs[:, dof:4], 0)
        np.testing.assert_array_equal(obs[:, 4 : 4 + dof], sin)
        np.testing.assert_array_equal(obs[:, 4 + dof : 8], 0)
        np.testing.assert_array_equal(obs[:, 8:10], target)
        np.testing.assert_array_equal(obs[:, 10 : 10 + dof], qvel)
        np.testing.assert_array_equal(obs[:, 10 + dof : 14], 0)
        np.testing.assert_array_equal(obs[:, 14:16], diff)


def test_pad_wrapper_is_generic_and_validates():
    env = gym.make("Reacher-v5")
    layout = {"cos": 2, "sin": 2, "target": 2, "qvel": 2, "fingertip_to_target": 2}
    padded = PadObservation(
        env, target_layout={"cos": 3, "sin": 3, "target": 2, "qvel": 3, "fingertip_to_target": 2}, source_layout=layout
    )
    obs, _ = padded.reset(seed=0)
    assert obs.shape == (13,) and obs[2] == 0 and obs[5] == 0 and obs[10] == 0
    with pytest.raises(ValueError, match="wider than the target"):
        PadObservation(gym.make(reacher_id(4)), target_layout={**REACHER_LAYOUT, "cos": 3})
    with pytest.raises(ValueError, match="not in the target layout"):
        PadObservation(env, target_layout={"cos": 2}, source_layout=layout)
    with pytest.raises(ValueError, match="has no observation_layout"):
        PadObservation(env, target_layout=REACHER_LAYOUT)


def test_same_seed_same_rollout():
    def rollout():
        venv = make_reacher_tasks(n_envs=2, seed=7, dofs=(3,), vectorized=False)[0]
        obs = [venv.reset()]
        for _ in range(5):
            obs.append(venv.step(np.full((2, 3), 0.3, dtype=np.float32))[0])
        return np.stack(obs)

    np.testing.assert_array_equal(rollout(), rollout())


def test_rgb_render():
    pytest.importorskip("OpenGL")
    env = gym.make(reacher_id(3), render_mode="rgb_array", width=64, height=64)
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as exc:  # no offscreen GL on this machine
        pytest.skip(f"offscreen rendering unavailable: {exc}")
    assert frame.shape == (64, 64, 3) and frame.std() > 0


def _inverse_kinematics(model, data, n, rng, restarts=8, iterations=100):
    """Joint angles putting the fingertip on the target: damped least squares with random restarts."""
    scratch = mujoco.MjData(model)
    tip, target = model.body("fingertip").id, model.body("target").id
    jac = np.zeros((3, model.nv))
    best, best_err = None, np.inf
    for restart in range(restarts):
        scratch.qpos[:] = data.qpos
        if restart:
            scratch.qpos[:n] = rng.uniform(-2.5, 2.5, size=n)
        for _ in range(iterations):
            mujoco.mj_kinematics(model, scratch)
            mujoco.mj_comPos(model, scratch)
            err = (scratch.xpos[target] - scratch.xpos[tip])[:2]
            mujoco.mj_jacBody(model, scratch, jac, None, tip)
            j = jac[:2, :n]
            scratch.qpos[:n] += j.T @ np.linalg.solve(j @ j.T + 1e-4 * np.eye(2), err)
            scratch.qpos[1:n] = np.clip(scratch.qpos[1:n], -2.95, 2.95)  # inside the +-3 rad limits
        mujoco.mj_kinematics(model, scratch)
        e = np.linalg.norm((scratch.xpos[target] - scratch.xpos[tip])[:2])
        if e < best_err:
            best, best_err = scratch.qpos[:n].copy(), e
    best[0] = data.qpos[0] + (best[0] - data.qpos[0] + np.pi) % (2 * np.pi) - np.pi  # unlimited base joint
    return best


@pytest.mark.parametrize("dof", [2, 3, 4])
def test_every_arm_reaches_random_goals_within_1cm(dof):
    """Inverse kinematics, then a joint PD controller through env.step: within 1 cm in 50 steps.

    Goals closer than 3 cm to the base are skipped: with Reacher-v5's +-3 rad elbow limit the
    2-DoF arm cannot fold closer than 1.8 cm (|0.1 - 0.11 e^{3i}|), a property of Reacher-v5 itself.
    """
    env = gym.make(reacher_id(dof))
    rng = np.random.default_rng(0)
    reached = 0
    for seed in range(25):
        env.reset(seed=seed)
        sim = env.unwrapped
        if np.linalg.norm(sim.goal) < 0.03:
            continue
        q_star = _inverse_kinematics(sim.model, sim.data, dof, rng)
        for _ in range(50):
            q, qd = sim.data.qpos[:dof], sim.data.qvel[:dof]
            _, _, _, truncated, info = env.step(np.clip(q_star - q - 0.2 * qd, -1, 1).astype(np.float32))
        assert truncated and info["distance"] < 0.01, (seed, info["distance"])
        reached += 1
    assert reached >= 20
