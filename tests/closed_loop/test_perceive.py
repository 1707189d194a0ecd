"""The belief memory of the closed loop (``perceive.remember``): a previous belief that
no current one holds coasts on at its velocity until it is older than the memory (the
blind memory where the sensor cannot see it whole)."""

import jax.numpy as jnp
import numpy as np

from jaxav.closed_loop.perceive import PerceptionConfig, in_full_view, remember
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


def test_a_belief_alongside_across_the_views_seam_is_kept_past_the_memory_until_the_blind_memory():
    # A car driving beside the ego (same speed) with its centre 0.5 m ahead: both crops cut it in two
    # (the front view keeps x >= 0, the rear one x <= 0), so its misses are no evidence that it is gone.
    cfg = PerceptionConfig(memory=1.0, blind_memory=2.0)
    boxes = jnp.array([[0.5, -3.5, 0.75, 4.5, 1.8, 1.5, 0.0]], jnp.float32)
    alongside = belief_from_boxes(boxes, jnp.array([9.0]), jnp.ones(1, bool), 4)
    empty = _beliefs([], speed=0.0)
    held, belief = [], alongside
    for cycle in range(1, 6):  # the ego keeps pace: at 9 m/s along x, its pose moves with the car
        ego_pose = jnp.array([9.0 * 0.5 * cycle, 0.0, 0.0])
        belief = remember(empty, belief, 0.5, ego_pose, cfg)
        held.append(int(np.sum(belief.valid)))
    assert held == [1, 1, 1, 1, 0]  # ages 0.5 ... 2.0 kept, 2.5 > blind_memory forgotten
    ahead = belief_from_boxes(boxes.at[0, 0].set(10.0), jnp.array([9.0]), jnp.ones(1, bool), 4)
    held, belief = [], ahead
    for cycle in range(1, 4):
        belief = remember(empty, belief, 0.5, jnp.array([9.0 * 0.5 * cycle, 0.0, 0.0]), cfg)
        held.append(int(np.sum(belief.valid)))
    assert held == [1, 1, 0]  # seen whole in the front view: forgotten after the memory (1.5 > 1 s)


def test_in_full_view_is_all_four_corners_inside_one_view_crop():
    cfg = PerceptionConfig()
    x_lo, y_lo, _, x_hi, y_hi, _ = cfg.point_range
    rng = np.random.default_rng(0)
    n = 400
    boxes = np.c_[rng.uniform(-80, 80, n), rng.uniform(-45, 45, n), np.zeros(n), rng.uniform(3, 6, n),
                  rng.uniform(1.5, 2.2, n), np.ones(n), rng.uniform(-np.pi, np.pi, n)].astype(np.float32)
    boxes[:100, 0] = rng.uniform(-4, 4, 100)  # many near the seam
    ego_pose = np.array([3.0, -2.0, 0.4], np.float32)
    belief = belief_from_boxes(jnp.asarray(boxes), jnp.zeros(n), jnp.ones(n, bool), n)
    got = np.asarray(in_full_view(belief, jnp.asarray(ego_pose), cfg))
    order = np.asarray(belief.centre)  # belief_from_boxes keeps slot order without nearest_to
    np.testing.assert_allclose(order, boxes[:, :2], rtol=0, atol=1e-5)

    def corners(b):
        c, s = np.cos(b[6]), np.sin(b[6])
        local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * 0.5 * b[3:5]
        return b[:2] + local @ np.array([[c, s], [-s, c]])

    expected = []
    for b in boxes:
        seen = False
        for view in (0.0, np.pi):
            yaw = ego_pose[2] + view
            c, s = np.cos(yaw), np.sin(yaw)
            rel = (corners(b) - ego_pose[:2]) @ np.array([[c, -s], [s, c]])
            seen |= bool(np.all((rel[:, 0] >= max(x_lo, 0.0)) & (rel[:, 0] <= x_hi)
                                & (rel[:, 1] >= y_lo) & (rel[:, 1] <= y_hi)))
        expected.append(seen)
    expected = np.array(expected)
    assert 0 < expected.sum() < n  # both kinds occur
    np.testing.assert_array_equal(got, expected)


def test_a_held_belief_carries_its_tracked_time_and_only_confirmed_ones_are_remembered():
    cfg = PerceptionConfig(memory=1.0, confirm=0.1)
    empty = _beliefs([], speed=0.0)
    car = _beliefs([10.0], speed=0.0)
    seen_twice = remember(car, car, 0.1, jnp.zeros(3), cfg)  # held: tracked grows by the frame's 0.1 s
    np.testing.assert_allclose(np.asarray(seen_twice.tracked)[np.asarray(seen_twice.valid)], [0.1])
    assert int(np.sum(remember(empty, seen_twice, 0.1, jnp.zeros(3), cfg).valid)) == 1  # confirmed: coasts
    assert int(np.sum(remember(empty, car, 0.1, jnp.zeros(3), cfg).valid)) == 0  # seen in one frame: not kept
    assert int(np.sum(remember(empty, car, 0.1, jnp.zeros(3), PerceptionConfig(memory=1.0)).valid)) == 1  # confirm 0
