"""The four multi-task families: registration, task API, rewards recomputed from MuJoCo state, vec envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_dtsinfer  # noqa: F401  (registers the envs)
from sb3_dtsinfer.envs import ENV_IDS, MAX_EPISODE_STEPS, PointNavEnv

ALL_IDS = list(ENV_IDS)
CONTINUOUS_IDS = ["MultiTaskCheetahVel-v0", "MultiTaskAntGoal-v0", "MultiTaskPointNav-v0"]
EXPECTED_KEYS = {
    "MultiTaskCheetahVel-v0": ("velocity",),
    "MultiTaskCheetahFwdBack-v0": ("direction",),
    "MultiTaskAntGoal-v0": ("goal",),
    "MultiTaskPointNav-v0": ("goal",),
}
PEARL_SPLIT_SIZES = {
    "MultiTaskCheetahVel-v0": (100, 30),
    "MultiTaskCheetahFwdBack-v0": (2, 2),
    "MultiTaskAntGoal-v0": (150, 30),
    "MultiTaskPointNav-v0": (80, 20),
}


def _random_actions(env: gym.Env, n: int, seed: int = 0) -> list[np.ndarray]:
    env.action_space.seed(seed)
    return [env.action_space.sample() for _ in range(n)]


@pytest.mark.filterwarnings("ignore:We recommend you to use a symmetric")  # PointNav's box is [-0.1, 0.1]^2
@pytest.mark.parametrize("env_id", ALL_IDS)
@pytest.mark.parametrize("oracle", [False, True])
def test_check_env(env_id: str, oracle: bool) -> None:
    env = gym.make(env_id, oracle=oracle)
    check_env(env.unwrapped, warn=True, skip_render_check=True)
    check_env(env, warn=True, skip_render_check=True)


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_registered_with_time_limit(env_id: str) -> None:
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == MAX_EPISODE_STEPS == 200
    env.reset(seed=0)
    for step, action in enumerate(_random_actions(env, MAX_EPISODE_STEPS), start=1):
        _, _, terminated, truncated, _ = env.step(action)
        assert not terminated
        assert truncated == (step == MAX_EPISODE_STEPS)


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_default_split_sizes_and_task_keys(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    assert (len(env.train_tasks), len(env.test_tasks)) == PEARL_SPLIT_SIZES[env_id]
    for task in env.train_tasks + env.test_tasks:
        assert tuple(task) == EXPECTED_KEYS[env_id]


@pytest.mark.parametrize("env_id", CONTINUOUS_IDS)
def test_splits_reproducible_sized_and_disjoint(env_id: str) -> None:
    first = gym.make(env_id, n_train_tasks=7, n_test_tasks=3, task_seed=5).unwrapped
    again = gym.make(env_id, n_train_tasks=7, n_test_tasks=3, task_seed=5).unwrapped
    other = gym.make(env_id, n_train_tasks=7, n_test_tasks=3, task_seed=6).unwrapped
    assert (len(first.train_tasks), len(first.test_tasks)) == (7, 3)
    assert first.train_tasks == again.train_tasks and first.test_tasks == again.test_tasks
    assert first.train_tasks != other.train_tasks
    train = {tuple(first.task_to_array(t)) for t in first.train_tasks}
    test = {tuple(first.task_to_array(t)) for t in first.test_tasks}
    assert len(train) == 7 and len(test) == 3 and not train & test


def test_fwd_back_has_its_two_directions_only() -> None:
    env = gym.make("MultiTaskCheetahFwdBack-v0").unwrapped
    assert env.train_tasks == env.test_tasks == [{"direction": 1.0}, {"direction": -1.0}]
    with pytest.raises(ValueError, match="exactly two tasks"):
        gym.make("MultiTaskCheetahFwdBack-v0", n_train_tasks=5)
    with pytest.raises(ValueError, match="direction"):
        env.set_task({"direction": 0.5})


@pytest.mark.parametrize("env_id", CONTINUOUS_IDS)
def test_task_distribution(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    values = np.array([env.task_to_array(t) for t in env.sample_tasks(4000, np.random.default_rng(0))])
    if env_id == "MultiTaskCheetahVel-v0":
        assert values.min() >= 0.0 and values.max() <= 3.0
        assert abs(values.mean() - 1.5) < 0.05
    elif env_id == "MultiTaskAntGoal-v0":
        radius = np.linalg.norm(values, axis=1)
        assert radius.max() <= 3.0
        # uniform on the disk: P(r < 1.5) = (1.5 / 3)^2 = 0.25
        assert abs(np.mean(radius < 1.5) - 0.25) < 0.03
    else:
        assert values.min() >= -1.0 and values.max() <= 1.0
        assert np.allclose(values.mean(axis=0), 0.0, atol=0.05)


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_set_task_applies_at_next_reset_and_via_options(env_id: str) -> None:
    env = gym.make(env_id)
    base = env.unwrapped
    first, second = base.test_tasks[0], base.test_tasks[-1]
    _, info = env.reset(seed=0, options={"task": first})
    assert base.task == first and info["task"] == first
    base.set_task(second)
    assert base.task == first, "set_task must wait for the next reset"
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["task"] == first
    _, info = env.reset()
    assert base.task == second and info["task"] == second
    with pytest.raises(ValueError, match="keys"):
        base.set_task({"not_a_key": 1.0})


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_observation_hides_the_task(env_id: str) -> None:
    """Same reset seed and actions give the same observations whatever the task; only the reward differs."""
    env = gym.make(env_id)
    tasks = env.unwrapped.test_tasks[:2]
    actions = _random_actions(env, 10)
    rollouts = []
    for task in tasks:
        obs, _ = env.reset(seed=3, options={"task": task})
        observations, rewards = [obs], []
        for action in actions:
            obs, reward, *_ = env.step(action)
            observations.append(obs)
            rewards.append(reward)
        rollouts.append((np.array(observations), np.array(rewards)))
    np.testing.assert_array_equal(rollouts[0][0], rollouts[1][0])
    assert not np.allclose(rollouts[0][1], rollouts[1][1])


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_oracle_appends_the_task(env_id: str) -> None:
    plain = gym.make(env_id)
    oracle = gym.make(env_id, oracle=True)
    task = oracle.unwrapped.test_tasks[0]
    obs_plain, _ = plain.reset(seed=1, options={"task": task})
    obs_oracle, _ = oracle.reset(seed=1, options={"task": task})
    task_array = oracle.unwrapped.task_to_array(task)
    assert oracle.observation_space.shape[0] == plain.observation_space.shape[0] + task_array.size
    np.testing.assert_allclose(obs_oracle[: obs_plain.size], obs_plain)
    np.testing.assert_allclose(obs_oracle[obs_plain.size :], task_array, rtol=1e-6)


@pytest.mark.parametrize("env_id", ["MultiTaskCheetahVel-v0", "MultiTaskCheetahFwdBack-v0"])
def test_cheetah_reward_recomputed_from_mujoco_state(env_id: str) -> None:
    env = gym.make(env_id)
    base = env.unwrapped
    reference = gym.make("HalfCheetah-v5")
    for task in base.test_tasks[:2]:
        env.reset(seed=4, options={"task": task})
        reference.reset(seed=4)
        for action in _random_actions(env, 20):
            x_before = base.data.qpos[0]
            _, reward, *_ = env.step(action)
            _, _, _, _, ref_info = reference.step(action)
            v_x = (base.data.qpos[0] - x_before) / base.dt
            assert base.dt == pytest.approx(0.05)
            assert v_x == pytest.approx(ref_info["x_velocity"]), "dynamics must be HalfCheetah-v5's"
            ctrl = 0.05 * np.sum(np.square(action))
            task_reward = -abs(v_x - task["velocity"]) if "velocity" in task else task["direction"] * v_x
            expected = task_reward - ctrl
            assert reward == pytest.approx(expected, rel=1e-6, abs=1e-6)


def test_ant_goal_reward_recomputed_from_mujoco_state() -> None:
    env = gym.make("MultiTaskAntGoal-v0")
    base = env.unwrapped
    task = base.test_tasks[0]
    obs, _ = env.reset(seed=2, options={"task": task})
    assert obs.shape == (29,)
    for action in _random_actions(env, 30):
        _, reward, terminated, _, _ = env.step(action)
        goal_cost = np.abs(base.data.qpos[0] - task["goal"][0]) + np.abs(base.data.qpos[1] - task["goal"][1])
        contact = 0.5e-3 * np.sum(np.clip(base.data.cfrc_ext, -1.0, 1.0) ** 2)
        expected = -goal_cost - 0.1 * np.sum(np.square(action)) - contact
        assert reward == pytest.approx(expected, rel=1e-6, abs=1e-6)
        assert not terminated
    assert base.dt == pytest.approx(0.05)


def test_ant_never_terminates_even_when_flipped() -> None:
    env = gym.make("MultiTaskAntGoal-v0")
    env.reset(seed=0)
    base = env.unwrapped
    qpos = base.data.qpos.copy()
    qpos[2] = 0.05  # torso on the floor: Ant-v5 would call this unhealthy
    base.set_state(qpos, base.data.qvel.copy())
    _, _, terminated, _, _ = env.step(env.action_space.sample())
    assert not terminated


def test_point_nav_dynamics_and_reward() -> None:
    env = gym.make("MultiTaskPointNav-v0")
    goal = (0.3, -0.6)
    obs, _ = env.reset(seed=0, options={"task": {"goal": goal}})
    np.testing.assert_array_equal(obs, np.zeros(2, dtype=np.float32))
    np.testing.assert_allclose(env.action_space.low, [-0.1, -0.1])
    np.testing.assert_allclose(env.action_space.high, [0.1, 0.1])
    position = np.zeros(2)
    for action in [np.array([0.1, -0.05]), np.array([0.02, 0.1]), np.array([-0.1, -0.1])]:
        obs, reward, *_ = env.step(action.astype(np.float32))
        position += action
        np.testing.assert_allclose(obs, position, atol=1e-6)
        assert reward == pytest.approx(-np.sum((position - np.array(goal)) ** 2), abs=1e-6)


def test_point_nav_renders_rgb() -> None:
    env = gym.make("MultiTaskPointNav-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    image = env.render()
    assert image.dtype == np.uint8 and image.shape == (128, 128, 3) and (image != 255).any()
    with pytest.raises(ValueError, match="render_mode"):
        PointNavEnv(render_mode="human")


def test_invalid_split_sizes_raise() -> None:
    with pytest.raises(ValueError, match="n_train_tasks"):
        gym.make("MultiTaskPointNav-v0", n_train_tasks=0)


@pytest.mark.parametrize(
    ("env_id", "vec_env_cls"),
    [
        ("MultiTaskPointNav-v0", DummyVecEnv),
        # a fresh subprocess (forkserver) has not imported sb3_dtsinfer: the module-qualified id imports it
        ("sb3_dtsinfer.envs:MultiTaskPointNav-v0", SubprocVecEnv),
    ],
)
def test_make_vec_env_two_envs(env_id: str, vec_env_cls: type) -> None:
    vec_env = make_vec_env(env_id, n_envs=2, seed=0, vec_env_cls=vec_env_cls)
    try:
        goal = {"goal": (0.5, -0.5)}
        vec_env.env_method("set_task", goal, indices=[1])
        obs = vec_env.reset()
        assert obs.shape == (2, 2)
        tasks = vec_env.get_attr("task")
        assert tasks[1] == goal and tasks[0] != goal
        _, rewards, _, infos = vec_env.step(np.zeros((2, 2), dtype=np.float32))
        assert infos[1]["task"] == goal
        assert rewards[1] == pytest.approx(-0.5, abs=1e-6)
    finally:
        vec_env.close()
