"""The escape oracle: a boxed-in start is unavoidable, a free road and the default
scenarios are savable."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxav.sim import env, escape
from jaxav.sim.scenario import ScenarioConfig, sample

ENV = env.EnvConfig()


def _boxed_in(gap_ahead: float, sides: bool):
    """The ego in lane 1 at 12 m/s, a stopped car ``gap_ahead`` m ahead in its lane and,
    with ``sides``, stopped cars beside that one in lanes 0 and 2 (a wall across the road
    but lane 3)."""
    sc = sample(jax.random.key(0), ScenarioConfig(num_vehicles=(0, 0), traffic_start="headway_cap"))
    lane_y = (jnp.arange(3) + 0.5) * 3.6  # the lane centres
    x = jnp.full(3, 0.5 * 4.5 + gap_ahead + 2.0)
    boxes = sc.vehicles.boxes.at[:3].set(jnp.stack([x, lane_y[jnp.array([1, 0, 2])], jnp.full(3, 0.8),
                                                     jnp.full(3, 4.0), jnp.full(3, 1.7), jnp.full(3, 1.5),
                                                     jnp.zeros(3)], -1))
    valid = sc.vehicles.valid.at[0].set(True).at[1:3].set(sides)
    vehicles = sc.vehicles.replace(boxes=boxes, valid=valid, speed=jnp.zeros_like(sc.vehicles.speed),
                                   desired_speed=jnp.zeros_like(sc.vehicles.speed))
    return sc.replace(ego_lane=jnp.asarray(1, jnp.int32), ego_state=jnp.array([0.0, float(lane_y[1]), 0.0, 12.0]),
                      vehicles=vehicles)


def test_boxed_in_start_is_unavoidable_and_an_open_side_saves_it():
    assert not bool(escape.savable(_boxed_in(8.0, sides=True), ENV))  # 12 m/s, 8 m: 9 m/s^2 needed
    assert bool(escape.savable(_boxed_in(8.0, sides=False), ENV))  # a lane change escapes
    assert bool(escape.savable(_boxed_in(20.0, sides=True), ENV))  # braking in lane escapes


def test_default_scenarios_are_savable():
    ok = jax.jit(jax.vmap(lambda k: escape.savable(sample(k, ScenarioConfig()), ENV)))(jax.random.split(
        jax.random.key(1), 64))
    assert np.asarray(ok).all()
