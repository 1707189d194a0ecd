"""The pure environment: ground-truth checks, done states, traffic that yields to a
yawed ego, and no drift at rest."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxav.sim import env
from jaxav.sim.scenario import ScenarioConfig

CFG = env.EnvConfig(scenario=ScenarioConfig(num_vehicles=(0, 0)))


step = jax.jit(env.step, static_argnums=2)


def test_collision_ends_the_episode_and_done_states_are_frozen(scene_with):
    car = [6.0, 5.4, 0.78, 4.0, 1.7, 1.56, 0.0]  # 6 m ahead, same lane, at rest
    state = env.init(scene_with([car], [0.0]), jax.random.key(1), CFG)
    assert not state.done and np.isclose(state.clearance, 6.0 - 2.25 - 2.0, atol=1e-5)
    for _ in range(10):
        state = step(state, jnp.zeros(2), CFG)
    assert state.collided and state.done and not state.reached
    frozen = step(state, jnp.array([3.0, 0.3]), CFG)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(frozen)):
        if jnp.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        np.testing.assert_array_equal(a, b)


def test_arrival_at_the_goal_and_the_time_limit(scene_with):
    sc = scene_with()
    sc = sc.replace(goal=jnp.array([6.0, 5.4, 0.0]))
    state = env.init(sc, jax.random.key(2), CFG)
    for _ in range(10):
        state = step(state, jnp.zeros(2), CFG)
    assert state.reached and state.done and not state.collided
    assert 4.0 <= float(state.distance_travelled) <= 8.0
    short = env.EnvConfig(scenario=CFG.scenario, max_steps=3)
    state = env.init(scene_with(), jax.random.key(2), short)
    for _ in range(5):
        state = step(state, jnp.zeros(2), short)
    assert int(state.step) == 3 and state.done and not state.reached


def test_ego_at_rest_does_not_drift(scene_with):
    state = env.init(scene_with(ego=(0.0, 5.4, 0.0, 0.0)), jax.random.key(3), CFG)
    for _ in range(20):
        state = step(state, jnp.zeros(2), CFG)
    np.testing.assert_allclose(state.scenario.ego_state, [0.0, 5.4, 0.0, 0.0], atol=1e-6)


def test_traffic_brakes_for_an_ego_yawed_across_its_lane(scene_with):
    # The ego stands across lane 1 (yaw 90 deg); its centre is outside the car's lane
    # band by its half-width, but its length reaches in.
    car = [-20.0, 1.8, 0.78, 4.0, 1.7, 1.56, 0.0]
    state = env.init(scene_with([car], [10.0], ego=(0.0, 3.4, np.pi / 2, 0.0)), jax.random.key(4), CFG)
    for _ in range(60):
        state = step(state, jnp.zeros(2), CFG)
    assert not state.collided
    assert float(state.scenario.vehicles.speed[0]) < 1.0
