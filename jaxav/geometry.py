"""Rigid-body and rotated-box geometry shared by the simulator, detector and planner.

A box is ``[x, y, z, l, w, h, yaw]``: centre (z at the box centre), length along the
heading, width, height, and yaw about +z measured from +x (KITTI LiDAR frame).
A pose is ``[x, y, yaw]``. All functions are written for one item and broadcast over
leading axes where stated; vmap them for anything else.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Wraps angles to [-pi, pi). A NumPy array or a Python number gives NumPy (the
    host-side KITTI code, in its precision), a JAX array a JAX array. Written with
    ``floor``: on a CPU ``%`` on floats is a scalar ``fmod`` call per element, ten times
    the cost, in the planner's inner loop."""
    floor = np.floor if isinstance(angle, (np.ndarray, np.generic, float, int)) else jnp.floor
    return angle - 2.0 * math.pi * floor((angle + math.pi) / (2.0 * math.pi))


def fast_atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """``atan2`` to float32 accuracy (polynomial of Abramowitz & Stegun 4.4.49, error
    below 1e-6 rad). It vectorises on a CPU, where ``jnp.arctan2`` is a scalar library
    call per element, ten times the cost (the planner's node ranking and steering)."""
    ax, ay = jnp.abs(x), jnp.abs(y)
    a = jnp.minimum(ax, ay) / jnp.maximum(jnp.maximum(ax, ay), 1e-30)
    s = a * a
    poly = 0.0
    for c in (0.0028662257, -0.0161657367, 0.0429096138, -0.0752896400, 0.1065626393, -0.1420889944, 0.1999355085,
              -0.3333314528, 1.0):
        poly = poly * s + c
    r = poly * a
    r = jnp.where(ay > ax, 0.5 * jnp.pi - r, r)
    r = jnp.where(x < 0, jnp.pi - r, r)
    return jnp.where(y < 0, -r, r)


def fast_tan(angle: jax.Array) -> jax.Array:
    """``tan`` for ``|angle| <= pi / 4`` (a steering angle) to float32 accuracy: the
    Cephes ``tanf`` polynomial ``x + x^3 P(x^2)`` without its range reduction (relative
    error below 1e-6 there; wrong outside). ``jnp.tan`` is a scalar library call per
    element on a CPU."""
    z = angle * angle
    poly = 0.0
    for c in (9.38540185543e-3, 3.11992232697e-3, 2.44301354525e-2, 5.34112807005e-2, 1.33387994085e-1,
              3.33331568548e-1):
        poly = poly * z + c
    return angle + angle * z * poly


def rotation_2d(yaw: jax.Array) -> jax.Array:
    """Rotation matrices ``[..., 2, 2]`` for yaw angles ``[...]`` (counter-clockwise)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


@functools.partial(jax.jit, inline=True)
def box_corners_bev(boxes: jax.Array) -> jax.Array:
    """Bird's-eye-view corners ``[..., 4, 2]`` of boxes ``[..., 7]``, counter-clockwise
    starting at the front-left corner."""
    half = 0.5 * boxes[..., 3:5]  # [..., 2] (l/2, w/2)
    signs = jnp.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])  # [4, 2]
    local = signs * half[..., None, :]  # [..., 4, 2]
    rot = rotation_2d(boxes[..., 6])  # [..., 2, 2]
    return jnp.einsum("...ij,...kj->...ki", rot, local) + boxes[..., None, 0:2]


def box_corners_3d(boxes: jax.Array) -> jax.Array:
    """3D corners ``[..., 8, 3]``: the four BEV corners at the bottom, then at the top."""
    bev = box_corners_bev(boxes)  # [..., 4, 2]
    z_lo = (boxes[..., 2] - 0.5 * boxes[..., 5])[..., None, None]
    z_hi = (boxes[..., 2] + 0.5 * boxes[..., 5])[..., None, None]
    bottom = jnp.concatenate([bev, jnp.broadcast_to(z_lo, bev.shape[:-1] + (1,))], -1)
    top = jnp.concatenate([bev, jnp.broadcast_to(z_hi, bev.shape[:-1] + (1,))], -1)
    return jnp.concatenate([bottom, top], -2)


def to_box_frame(points: jax.Array, box: jax.Array) -> jax.Array:
    """Points ``[N, 3]`` expressed in the frame of one box ``[7]`` (origin at its centre,
    x along its heading)."""
    rot = rotation_2d(-box[6])
    xy = (points[:, :2] - box[:2]) @ rot.T
    return jnp.concatenate([xy, points[:, 2:3] - box[2]], -1)


@functools.partial(jax.jit, inline=True)
def points_in_boxes(points: jax.Array, boxes: jax.Array, margin: float = 0.0) -> jax.Array:
    """Membership ``[N, K]`` of points ``[N, >=3]`` in boxes ``[K, 7]``, each box grown by
    ``margin`` metres on every side (a negative margin shrinks it)."""
    local = jax.vmap(lambda b: to_box_frame(points[:, :3], b), out_axes=1)(boxes)  # [N, K, 3]
    half = 0.5 * boxes[None, :, 3:6] + margin  # [1, K, 3] (l, w, h) halves
    return jnp.all(jnp.abs(local) <= half, axis=-1)


def transform_poses(poses: jax.Array, frame: jax.Array) -> jax.Array:
    """Expresses world poses ``[..., 3]`` (x, y, yaw) in the frame given by pose ``[3]``."""
    rot = rotation_2d(-frame[2])
    xy = jnp.einsum("ij,...j->...i", rot, poses[..., :2] - frame[:2])
    return jnp.concatenate([xy, wrap_angle(poses[..., 2:3] - frame[2])], -1)


def world_boxes_to_frame(boxes: jax.Array, frame: jax.Array, z_offset: float = 0.0) -> jax.Array:
    """Expresses world boxes ``[..., 7]`` in the frame of pose ``[3]`` whose origin sits
    ``z_offset`` metres above the world ground (e.g. the LiDAR mount height)."""
    pose = transform_poses(boxes[..., jnp.array([0, 1, 6])], frame)
    z = boxes[..., 2:3] - z_offset
    return jnp.concatenate([pose[..., :2], z, boxes[..., 3:6], pose[..., 2:3]], -1)


def bev_boxes_overlap(box_a: jax.Array, box_b: jax.Array) -> jax.Array:
    """Whether two rotated boxes ``[7]`` overlap in bird's-eye view (separating-axis
    theorem on the four edge normals; touching counts as overlapping)."""
    ca, cb = box_corners_bev(box_a), box_corners_bev(box_b)  # [4, 2]
    axes = jnp.concatenate([rotation_2d(box_a[6]).T, rotation_2d(box_b[6]).T], 0)  # [4, 2]
    pa, pb = ca @ axes.T, cb @ axes.T  # [4 corners, 4 axes]
    separated = (pa.max(0) < pb.min(0)) | (pb.max(0) < pa.min(0))
    return ~jnp.any(separated)


def bev_box_distance(box_a: jax.Array, box_b: jax.Array) -> jax.Array:
    """Euclidean distance ``[]`` between two rotated boxes ``[7]`` in bird's-eye view,
    0 where they overlap (``bev_boxes_overlap``). Between disjoint convex polygons the
    nearest points include a corner of one of them, so it is the smallest distance of
    a corner of either box to the other box."""

    def corners_to_box(corners: jax.Array, box: jax.Array) -> jax.Array:
        local = (corners - box[:2]) @ rotation_2d(box[6])  # [4, 2] in the box frame
        outside = jnp.maximum(jnp.abs(local) - 0.5 * box[3:5], 0.0)
        return jnp.sqrt(jnp.min(jnp.sum(outside**2, -1)))

    gap = jnp.minimum(corners_to_box(box_corners_bev(box_a), box_b), corners_to_box(box_corners_bev(box_b), box_a))
    return jnp.where(bev_boxes_overlap(box_a, box_b), 0.0, gap)


_MAX_VERTICES = 8  # a quadrilateral clipped by four half-planes has at most 8 vertices


def _clip_by_edge(
    px: jax.Array, py: jax.Array, count: jax.Array, p0: tuple[jax.Array, jax.Array], p1: tuple[jax.Array, jax.Array]
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One Sutherland-Hodgman step on a batch of convex polygons: vertex coordinates
    ``px, py [8, ...]`` (the first ``count [...]`` used, counter-clockwise) clipped to
    the half-plane left of the directed line ``p0 -> p1`` (each ``(x, y)``, ``[...]``).
    The vertex axis leads so that the batch is the contiguous, vectorised one."""
    slot = jnp.arange(_MAX_VERTICES).reshape((-1,) + (1,) * count.ndim)  # [8, 1...]
    last = slot == count - 1
    nx = jnp.where(last, px[0], jnp.roll(px, -1, 0))  # [8, ...] next vertex, wrapping
    ny = jnp.where(last, py[0], jnp.roll(py, -1, 0))
    ex, ey = p1[0] - p0[0], p1[1] - p0[1]
    # [8, ...] the side of each vertex, >= 0 inside. Within rounding of the line it is 0: XLA
    # may compute it once per use, contracting the products into an FMA in some uses and not
    # in others (seen at its lowest optimisation level), and a vertex on a collinear edge was
    # then outside as a vertex but inside as the end of an edge: dropped, not replaced.
    term_y, term_x = ex * (py - p0[1]), ey * (px - p0[0])
    d = term_y - term_x
    d = jnp.where(jnp.abs(d) <= 1e-6 * (jnp.abs(term_y) + jnp.abs(term_x)), 0.0, d)
    d_next = jnp.where(last, d[0], jnp.roll(d, -1, 0))
    inside = d >= 0
    # An edge adds its intersection only where it crosses the line strictly: a vertex on the
    # line is kept as itself, so touching or collinear edges add no duplicate vertices that
    # could overflow the 8 slots.
    crossing = ((d > 0) & (d_next < 0)) | ((d < 0) & (d_next > 0))
    t = d / jnp.where(crossing, d - d_next, 1.0)
    rest = px.shape[1:]
    cand_x = jnp.stack([px, px + t * (nx - px)], 1).reshape((2 * _MAX_VERTICES,) + rest)  # [16, ...]
    cand_y = jnp.stack([py, py + t * (ny - py)], 1).reshape((2 * _MAX_VERTICES,) + rest)
    used = slot < count
    keep = jnp.stack([used & inside, used & crossing], 1).reshape((2 * _MAX_VERTICES,) + rest)
    kept_so_far = jnp.cumsum(keep, 0)  # [16, ...]
    source = jnp.sum(kept_so_far[None] <= slot[:, None], 1)  # [8, ...] candidate of each output slot
    source = jnp.minimum(source, 2 * _MAX_VERTICES - 1)
    new_x, new_y = jnp.zeros_like(px), jnp.zeros_like(py)
    for j in range(2 * _MAX_VERTICES):  # one select per candidate: as a gather, 10x slower on CPU batches
        new_x = jnp.where(source == j, cand_x[j], new_x)
        new_y = jnp.where(source == j, cand_y[j], new_y)
    return new_x, new_y, jnp.minimum(kept_so_far[-1], _MAX_VERTICES)


def bev_intersection_area(box_a: jax.Array, box_b: jax.Array) -> jax.Array:
    """Exact area ``[...]`` of the bird's-eye-view intersection of rotated boxes
    ``[..., 7]`` (broadcast against each other): the rectangle of ``box_a`` clipped by
    the four edges of ``box_b`` (Sutherland-Hodgman with fixed-size buffers), then the
    shoelace formula. Coordinates are taken relative to the centre of ``box_a`` for
    float32 precision."""
    box_a, box_b = jnp.broadcast_arrays(box_a, box_b)
    origin = box_a[..., None, :2]
    ca = jnp.moveaxis(box_corners_bev(box_a) - origin, -2, 0)  # [4, ..., 2] counter-clockwise
    cb = jnp.moveaxis(box_corners_bev(box_b) - origin, -2, 0)
    pad = jnp.zeros((_MAX_VERTICES - 4,) + ca.shape[1:-1], ca.dtype)
    px, py = jnp.concatenate([ca[..., 0], pad], 0), jnp.concatenate([ca[..., 1], pad], 0)  # [8, ...]
    count = jnp.full(box_a.shape[:-1], 4)
    for i in range(4):
        j = (i + 1) % 4
        px, py, count = _clip_by_edge(px, py, count, (cb[i, ..., 0], cb[i, ..., 1]), (cb[j, ..., 0], cb[j, ..., 1]))
    slot = jnp.arange(_MAX_VERTICES).reshape((-1,) + (1,) * count.ndim)
    last = slot == count - 1
    nx = jnp.where(last, px[0], jnp.roll(px, -1, 0))
    ny = jnp.where(last, py[0], jnp.roll(py, -1, 0))
    area = 0.5 * jnp.sum(jnp.where(slot < count, px * ny - py * nx, 0.0), 0)
    return jnp.maximum(area, 0.0)


@functools.partial(jax.jit, inline=True)
def bev_iou(box_a: jax.Array, box_b: jax.Array) -> jax.Array:
    """Bird's-eye-view intersection over union ``[...]`` of rotated boxes ``[..., 7]``
    (broadcast against each other)."""
    inter = bev_intersection_area(box_a, box_b)
    union = box_a[..., 3] * box_a[..., 4] + box_b[..., 3] * box_b[..., 4] - inter
    return inter / jnp.maximum(union, 1e-9)


@functools.partial(jax.jit, inline=True)
def iou_3d(box_a: jax.Array, box_b: jax.Array) -> jax.Array:
    """3D intersection over union ``[...]`` of boxes ``[..., 7]`` rotated about z
    (broadcast against each other): the BEV intersection area times the overlap of the
    height intervals."""
    top = jnp.minimum(box_a[..., 2] + 0.5 * box_a[..., 5], box_b[..., 2] + 0.5 * box_b[..., 5])
    bottom = jnp.maximum(box_a[..., 2] - 0.5 * box_a[..., 5], box_b[..., 2] - 0.5 * box_b[..., 5])
    inter = bev_intersection_area(box_a, box_b) * jnp.maximum(top - bottom, 0.0)
    union = jnp.prod(box_a[..., 3:6], -1) + jnp.prod(box_b[..., 3:6], -1) - inter
    return inter / jnp.maximum(union, 1e-9)


@functools.partial(jax.jit, inline=True)
def bev_iou_matrix(boxes_a: jax.Array, boxes_b: jax.Array) -> jax.Array:
    """Pairwise BEV IoU ``[N, M]`` of boxes ``[N, 7]`` and ``[M, 7]``."""
    return bev_iou(boxes_a[:, None], boxes_b[None, :])


@functools.partial(jax.jit, inline=True)
def iou_3d_matrix(boxes_a: jax.Array, boxes_b: jax.Array) -> jax.Array:
    """Pairwise 3D IoU ``[N, M]`` of boxes ``[N, 7]`` and ``[M, 7]``."""
    return iou_3d(boxes_a[:, None], boxes_b[None, :])


def nms(
    boxes: jax.Array,
    scores: jax.Array,
    valid: jax.Array,
    iou_threshold: float,
    max_output: int,
    pre_max: int | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Fixed-size rotated non-maximum suppression on the BEV IoU.

    Keeps the ``pre_max`` best-scoring valid boxes of ``boxes [N, 7]`` (``scores [N]``,
    ``valid [N]``; all when ``None``), then greedily takes the best remaining box and
    drops every remaining box whose IoU with it exceeds ``iou_threshold``, until
    ``max_output`` boxes are taken or none remains. Returns ``indices [max_output]`` into
    ``boxes`` in decreasing score order and ``valid [max_output]``; unused slots hold
    index 0 and ``False``. Each step computes one row of IoUs, so memory stays O(N)."""
    pre = boxes.shape[0] if pre_max is None else min(pre_max, boxes.shape[0])
    _, order = jax.lax.top_k(jnp.where(valid, scores, -jnp.inf), pre)  # [P] best first
    candidates = boxes[order]  # [P, 7]
    slot = jnp.arange(pre)

    def cond(state):
        step, alive, _, _ = state
        return (step < max_output) & jnp.any(alive)

    def body(state):
        step, alive, out_idx, out_valid = state
        best = jnp.argmax(alive)  # the first alive candidate is the best-scoring one
        iou = bev_iou(candidates[best], candidates)  # [P]
        alive = alive & (iou <= iou_threshold) & (slot != best)
        return step + 1, alive, out_idx.at[step].set(order[best]), out_valid.at[step].set(True)

    init = (jnp.asarray(0), valid[order], jnp.zeros(max_output, jnp.int32), jnp.zeros(max_output, bool))
    _, _, indices, out_valid = jax.lax.while_loop(cond, body, init)
    return indices, out_valid
