"""The belief memory of the closed loop (``perceive.remember``): a previous belief that
no current one holds coasts on at its velocity until it is older than the memory."""

import jax.numpy as jnp
import numpy as np

from jaxav.closed_loop.perceive import PerceptionConfig, remember
from jaxav.datatypes import belief_from_boxes

CFG = PerceptionConfig(memory=1.0, association_radius=2.5)


def _beliefs(xs, speed, capacity=4):
    boxes = jnp.array([[x, 5.4, 0.75, 4.0, 1.7, 1.5, 0.0] for x in xs], jnp.float32).reshape(-1, 7)
    return belief_from_boxes(boxes, jnp.full(len(xs), speed, jnp.float32), jnp.ones(len(xs), bool), capacity)


def test_a_missed_belief_coasts_at_its_velocity_and_a_held_one_is_not_doubled():
    previous = _beliefs([10.0, 30.0], speed=4.0)  # both seen 0.5 s ago, moving at 4 m/s
    current = _beliefs([32.2], speed=4.0)  # the second is seen again (2 m on), the first is missed
    fused = remember(current, previous, 0.5, jnp.zeros(2), CFG)
    valid = np.asarray(fused.valid)
    centres, ages = np.asarray(fused.centre)[valid], np.asarray(fused.age)[valid]
    assert valid.sum() == 2  # the held one once, the missed one remembered
    np.testing.assert_allclose(centres[:, 0], [12.0, 32.2])  # nearest first; 10 + 4 * 0.5
    np.testing.assert_allclose(ages, [0.5, 0.0])


def test_a_belief_older_than_the_memory_is_forgotten():
    previous = _beliefs([10.0], speed=0.0)
    empty = _beliefs([], speed=0.0)
    kept = remember(empty, previous, 0.5, jnp.zeros(2), CFG)
    again = remember(empty, kept, 0.5, jnp.zeros(2), CFG)
    gone = remember(empty, again, 0.5, jnp.zeros(2), CFG)
    assert [int(np.sum(b.valid)) for b in (kept, again, gone)] == [1, 1, 0]  # ages 0.5, 1.0, 1.5 > 1 s
    assert int(np.sum(remember(empty, previous, 0.5, jnp.zeros(2), PerceptionConfig(memory=0.0)).valid)) == 0


def test_the_slots_keep_the_nearest_of_current_and_remembered_beliefs():
    previous = _beliefs([5.0, 50.0, 60.0, 70.0], speed=0.0)
    current = _beliefs([20.0, 40.0, 80.0], speed=0.0)
    fused = remember(current, previous, 0.5, jnp.zeros(2), CFG)
    distance = np.linalg.norm(np.asarray(fused.centre), axis=-1)
    brute = np.sort(np.linalg.norm(np.array([[x, 5.4] for x in (5, 20, 40, 50, 60, 70, 80)]), axis=-1))[:4]
    np.testing.assert_allclose(distance, brute, rtol=1e-6)
