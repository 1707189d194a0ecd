"""Rotated-box geometry against shapely and brute-force NumPy oracles."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shapely.geometry import Polygon

from jaxav import geometry as G


def _random_boxes(rng: np.random.Generator, n: int, spread: float = 4.0) -> np.ndarray:
    xy = rng.uniform(-spread, spread, size=(n, 2))
    z = rng.uniform(-0.5, 0.5, size=(n, 1))
    lwh = rng.uniform([0.5, 0.3, 0.5], [5.0, 2.5, 2.0], size=(n, 3))
    yaw = rng.uniform(-np.pi, np.pi, size=(n, 1))
    return np.concatenate([xy, z, lwh, yaw], -1).astype(np.float32)


def _polygon(box: np.ndarray) -> Polygon:
    c, s = np.cos(box[6]), np.sin(box[6])
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * box[3:5] / 2
    return Polygon(local @ np.array([[c, s], [-s, c]]) + box[:2])


def _shapely_ious(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    a, b = a.astype(np.float64), b.astype(np.float64)
    inter = _polygon(a).intersection(_polygon(b)).area
    bev = inter / (a[3] * a[4] + b[3] * b[4] - inter)
    dz = max(0.0, min(a[2] + a[5] / 2, b[2] + b[5] / 2) - max(a[2] - a[5] / 2, b[2] - b[5] / 2))
    return bev, inter * dz / (np.prod(a[3:6]) + np.prod(b[3:6]) - inter * dz)


def _special_pairs() -> list[tuple[list[float], list[float]]]:
    b = [1.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.3]
    return [
        (b, b),  # identical
        (b, [30.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.3]),  # disjoint
        (b, [1.0, 2.0, 0.0, 2.0, 1.0, 1.0, 0.3]),  # contained, same heading
        (b, [1.2, 2.1, 0.2, 1.0, 0.5, 0.5, 1.1]),  # contained, rotated
        ([0, 0, 0, 2, 2, 1, 0], [2, 0, 0, 2, 2, 1, 0]),  # touching along an edge
        ([0, 0, 0, 2, 2, 1, 0], [2, 2, 0, 2, 2, 1, 0]),  # touching at a corner
        ([0, 0, 0, 2, 2, 1, 0], [0, 0, 0, 2, 2, 1, np.pi / 4]),  # square rotated 45 deg
        ([0, 0, 0, 4, 1, 1, 0], [0, 0, 0, 4, 1, 1, np.pi / 2]),  # cross
        ([0, 0, 0, 4, 2, 1, 0], [0, 0, 0, 4, 2, 1, np.pi]),  # identical footprint, flipped
        ([0, 0, 0, 4, 2, 1, 0], [1, 0, 0.9, 4, 2, 1, 0]),  # shifted in x and z
        ([50, 40, 0, 4, 2, 1, 0.2], [50.5, 40.3, 0, 4, 2, 1, 0.9]),  # far from the origin
    ]


@pytest.mark.parametrize("pair", _special_pairs())
def test_iou_special_cases_against_shapely(pair):
    a, b = np.asarray(pair[0], np.float32), np.asarray(pair[1], np.float32)
    bev, iou3 = _shapely_ious(a, b)
    np.testing.assert_allclose(G.bev_iou(jnp.asarray(a), jnp.asarray(b)), bev, atol=2e-5)
    np.testing.assert_allclose(G.bev_iou(jnp.asarray(b), jnp.asarray(a)), bev, atol=2e-5)
    np.testing.assert_allclose(G.iou_3d(jnp.asarray(a), jnp.asarray(b)), iou3, atol=2e-5)


def _edge_sharing_pairs() -> tuple[np.ndarray, np.ndarray]:
    """Pairs of boxes whose edges are collinear or whose corners lie on each other's edges
    (cars in one lane, a box nested in another with the same width, the same footprint
    turned by 90 degrees), at headings where the rounding differs."""
    a_rows, b_rows = [], []
    for yaw in (0.0, 0.3, 1.0, np.pi / 2):
        a = np.array([18.0, 0.0, -0.8, 4.0, 2.0, 1.5, yaw])
        heading, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
        for along in (0.0, 1.0, 2.8, 4.0):
            for lateral in (0.0, 1.0, 2.0):
                b = a.copy()
                b[:2] += along * heading + lateral * left
                a_rows.append(a), b_rows.append(b)
        a_rows += [a, a]
        b_rows += [np.r_[a[:3], 2.0, 2.0, 1.5, yaw], np.r_[a[:3], 2.0, 4.0, 1.5, yaw + np.pi / 2]]
    return np.asarray(a_rows, np.float32), np.asarray(b_rows, np.float32)


def test_jitted_iou_of_boxes_sharing_edges_against_shapely():
    # Jitted, as the detector runs it: XLA may compute a vertex's side of a clipping line
    # differently in each of its uses there; a vertex on a shared edge was then lost
    # (a nested box's IoU 0.35 instead of 1 at the suite's optimisation level).
    a, b = _edge_sharing_pairs()
    oracle = np.array([_shapely_ious(x, y) for x, y in zip(a, b)])
    np.testing.assert_allclose(jax.jit(G.bev_iou)(a, b), oracle[:, 0], atol=2e-5)
    np.testing.assert_allclose(jax.jit(G.bev_iou)(b, a), oracle[:, 0], atol=2e-5)
    np.testing.assert_allclose(jax.jit(G.iou_3d)(a, b), oracle[:, 1], atol=2e-5)


def test_square_rotated_45_degrees_gives_the_octagon():
    a = jnp.array([0.0, 0, 0, 2, 2, 1, 0])
    b = a.at[6].set(np.pi / 4)
    np.testing.assert_allclose(G.bev_intersection_area(a, b), 8 * (np.sqrt(2) - 1), rtol=1e-5)


def test_iou_matrices_on_random_boxes_against_shapely():
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 24), _random_boxes(rng, 20)
    bev = np.asarray(jax.jit(G.bev_iou_matrix)(a, b))
    iou3 = np.asarray(jax.jit(G.iou_3d_matrix)(a, b))
    oracle = np.array([[_shapely_ious(x, y) for y in b] for x in a])  # [24, 20, 2]
    assert np.mean(oracle[..., 0] > 0) > 0.2  # the draw overlaps often enough to test
    np.testing.assert_allclose(bev, oracle[..., 0], atol=2e-5)
    np.testing.assert_allclose(iou3, oracle[..., 1], atol=2e-5)
    np.testing.assert_allclose(np.diag(np.asarray(G.bev_iou_matrix(a, a))), 1.0, atol=1e-5)


def _nms_oracle(boxes, scores, valid, threshold, max_output, pre_max):
    order = [i for i in np.argsort(-scores, kind="stable") if valid[i]][:pre_max]
    keep = []
    for i in order:
        if len(keep) == max_output:
            break
        if all(_shapely_ious(boxes[i], boxes[j])[0] <= threshold for j in keep):
            keep.append(i)
    return keep


@pytest.mark.parametrize("seed,threshold,max_output,pre_max", [(0, 0.3, 20, 40), (1, 0.1, 8, None), (2, 0.7, 50, 64)])
def test_nms_against_brute_force(seed, threshold, max_output, pre_max):
    rng = np.random.default_rng(seed)
    boxes = _random_boxes(rng, 64, spread=6.0)
    scores = rng.permutation(64).astype(np.float32) / 64
    valid = rng.uniform(size=64) < 0.8
    fn = jax.jit(G.nms, static_argnames=("iou_threshold", "max_output", "pre_max"))
    idx, ok = fn(boxes, scores, valid, iou_threshold=threshold, max_output=max_output, pre_max=pre_max)
    keep = _nms_oracle(boxes, scores, valid, threshold, max_output, 64 if pre_max is None else pre_max)
    assert idx.shape == (max_output,) and ok.shape == (max_output,)
    assert list(np.asarray(idx)[np.asarray(ok)]) == keep
    assert not np.any(np.asarray(ok)[len(keep):]) and np.all(np.asarray(idx)[len(keep):] == 0)


def test_nms_with_nothing_valid_returns_an_empty_mask():
    boxes = _random_boxes(np.random.default_rng(3), 10)
    idx, ok = G.nms(jnp.asarray(boxes), jnp.ones(10), jnp.zeros(10, bool), 0.5, 4)
    assert not np.any(ok) and np.all(idx == 0)


def test_points_in_boxes_against_brute_force():
    rng = np.random.default_rng(4)
    boxes = _random_boxes(rng, 6)
    points = rng.uniform([-7, -7, -1.5], [7, 7, 1.5], size=(3000, 3)).astype(np.float32)
    for margin in (0.0, 0.3, -0.2):
        inside = np.asarray(G.points_in_boxes(jnp.asarray(points), jnp.asarray(boxes), margin))
        oracle = np.zeros((3000, 6), bool)
        for k, b in enumerate(boxes.astype(np.float64)):
            c, s = np.cos(b[6]), np.sin(b[6])
            d = points - b[:3]
            lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
            oracle[:, k] = (np.abs(lx) <= b[3] / 2 + margin) & (np.abs(ly) <= b[4] / 2 + margin) & (np.abs(d[:, 2]) <= b[5] / 2 + margin)
        assert np.sum(oracle) > 50
        np.testing.assert_array_equal(inside, oracle)


def test_bev_boxes_overlap_against_shapely():
    rng = np.random.default_rng(5)
    a, b = _random_boxes(rng, 300), _random_boxes(rng, 300)
    got = np.asarray(jax.vmap(G.bev_boxes_overlap)(jnp.asarray(a), jnp.asarray(b)))
    oracle = np.array([_polygon(x).intersects(_polygon(y)) for x, y in zip(a, b)])
    assert 0.2 < oracle.mean() < 0.9
    np.testing.assert_array_equal(got, oracle)


def test_bev_box_distance_against_shapely():
    rng = np.random.default_rng(6)
    a, b = _random_boxes(rng, 300), _random_boxes(rng, 300)
    got = np.asarray(jax.vmap(G.bev_box_distance)(jnp.asarray(a), jnp.asarray(b)))
    oracle = np.array([_polygon(x).distance(_polygon(y)) for x, y in zip(a, b)])
    assert 0.2 < np.mean(oracle > 0) < 0.9
    np.testing.assert_allclose(got, oracle, atol=1e-4)


def test_fast_atan2_is_float32_accurate():
    y, x = np.random.default_rng(0).normal(size=(2, 10_000))
    y[:3], x[:3] = (0.0, 1.0, -1.0), (-1.0, 0.0, 0.0)  # on the axes
    np.testing.assert_allclose(G.fast_atan2(jnp.asarray(y), jnp.asarray(x)), np.arctan2(y, x), atol=1e-6)


def test_fast_tan_is_float32_accurate_up_to_a_quarter_turn():
    angle = np.linspace(-np.pi / 4, np.pi / 4, 10_001)
    np.testing.assert_allclose(G.fast_tan(jnp.asarray(angle, jnp.float32)), np.tan(angle), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("as_jax", [False, True])
def test_wrap_angle_matches_the_remainder_form(as_jax):
    angle = np.concatenate([np.random.default_rng(1).uniform(-20.0, 20.0, 1000), [-np.pi, 0.0, np.pi, 3 * np.pi]])
    expected = np.mod(angle + np.pi, 2 * np.pi) - np.pi
    got = G.wrap_angle(jnp.asarray(angle, jnp.float32) if as_jax else angle)
    assert isinstance(got, jax.Array) == as_jax
    assert np.all((np.asarray(got) >= -np.pi - 1e-6) & (np.asarray(got) < np.pi + 1e-6))
    np.testing.assert_allclose(np.cos(got), np.cos(expected), atol=1e-5)  # equal up to a whole turn at +-pi
    interior = np.abs(np.abs(expected) - np.pi) > 1e-4
    np.testing.assert_allclose(np.asarray(got)[interior], expected[interior], atol=1e-5 if as_jax else 1e-12)
