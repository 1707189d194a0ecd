"""The brax adapter: shapes under jit, brax's training wrappers, the collision penalty,
and the observation of a hand-made scene against NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.wrappers import training

from jaxav.closed_loop import brax_env
from jaxav.sim import env
from jaxav.sim.scenario import ScenarioConfig

CFG = env.EnvConfig(scenario=ScenarioConfig(num_vehicles=(0, 0)), max_steps=20)


def test_reset_and_step_shapes_under_jit():
    driving = brax_env.DrivingEnv(CFG, num_observed=8)
    assert driving.observation_size == 51 and driving.action_size == 2 and driving.backend == "jaxav"
    state = jax.jit(driving.reset)(jax.random.PRNGKey(0))
    assert isinstance(state.pipeline_state, env.EnvState)
    assert state.obs.shape == (51,) and state.reward.shape == () and state.done.shape == ()
    nxt = jax.jit(driving.step)(state, jnp.array([0.5, -0.2]))
    assert nxt.obs.shape == (51,) and np.isfinite(nxt.reward) and set(nxt.metrics) == {"collided", "reached"}
    assert int(nxt.pipeline_state.step) == 1


def test_brax_training_wrappers_drive_four_envs():
    driving = brax_env.DrivingEnv(env.EnvConfig(max_steps=20))  # with traffic
    wrapped = training.wrap(driving, episode_length=8)  # Vmap + Episode + AutoReset
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(1), 4))
    actions = jax.random.uniform(jax.random.PRNGKey(2), (30, 4, 2), minval=-1.0, maxval=1.0)

    @jax.jit
    def rollout(state, actions):
        def one(state, action):
            state = wrapped.step(state, action)
            return state, (state.reward, state.done, state.info["steps"], state.pipeline_state.step)
        return jax.lax.scan(one, state, actions)

    state, (reward, done, steps, env_steps) = rollout(state, actions)
    assert state.obs.shape == (4, 51) and reward.shape == (30, 4) and np.all(np.isfinite(reward))
    assert np.all(steps <= 8) and np.all(env_steps <= steps)  # ended episodes start over
    assert np.all(done[steps == 8] == 1.0) and np.any(steps == 8)  # truncated at the episode length


def test_collision_gives_the_penalty_and_ends_the_episode(scene_with):
    driving = brax_env.DrivingEnv(CFG)
    car = [6.0, 5.4, 0.78, 4.0, 1.7, 1.56, 0.0]  # 6 m ahead, same lane, at rest
    state = driving.from_env_state(env.init(scene_with([car], [0.0], (0.0, 5.4, 0.0, 8.0)), jax.random.key(1), CFG))
    step = jax.jit(driving.step)
    for _ in range(10):
        nxt = step(state, jnp.zeros(2))
        if nxt.done:
            break
        assert nxt.reward > 0.0  # heading for the goal ahead
        state = nxt
    assert nxt.pipeline_state.collided and nxt.done == 1.0 and nxt.metrics["collided"] == 1.0
    progress = env.goal_distance(state.pipeline_state.scenario) - env.goal_distance(nxt.pipeline_state.scenario)
    np.testing.assert_allclose(nxt.reward, progress - brax_env.COLLISION_PENALTY, atol=1e-5)
    after = step(nxt, jnp.array([1.0, 1.0]))
    assert after.reward == 0.0 and after.done == 1.0  # a done episode stays put


def test_observation_of_a_hand_made_scene_matches_numpy(scene_with):
    cars = np.array([
        [30.0, 9.0, 0.78, 4.0, 1.7, 1.56, 0.1],
        [14.0, 2.0, 0.78, 4.2, 1.8, 1.56, -0.2],
        [-8.0, 5.0, 0.78, 3.8, 1.6, 1.56, 0.0],
    ], np.float32)
    speeds = np.array([9.0, 0.0, 11.0], np.float32)
    ego = np.array([10.0, 5.0, 0.3, 7.0], np.float32)
    sc = scene_with(cars, speeds, ego)
    goal = np.asarray(sc.goal)

    def local(xy, yaw):
        c, s = np.cos(ego[2]), np.sin(ego[2])
        d = xy - ego[:2]
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]), yaw - ego[2]

    order = np.argsort(np.linalg.norm(cars[:, :2] - ego[:2], axis=1))
    rows = []
    for i in order:
        xy, rel = local(cars[i, :2], cars[i, 6])
        rows.append([xy[0], xy[1], np.cos(rel), np.sin(rel), speeds[i], 1.0])
    expected = np.concatenate([[ego[3]], local(goal[:2], 0.0)[0], np.ravel(rows), np.zeros(6 * 2)])
    np.testing.assert_allclose(brax_env.observation(sc, 5), expected, atol=1e-4)
    np.testing.assert_allclose(brax_env.observation(sc, 2), expected[:3 + 12], atol=1e-4)  # the nearest two
