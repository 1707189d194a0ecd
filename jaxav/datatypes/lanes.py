"""Lane centre lines as polylines with arc-length (Frenet) coordinates, a fixed-shape pytree.

A lane is a polyline of up to ``P`` points with its width; ``L`` lanes with a valid
mask. A point's Frenet coordinates on a lane are ``s``, the arc length of its nearest
point on the centre line, and ``d``, its signed distance from it (left positive, the
world's ``y`` convention along a lane drawn towards ``+x``); ``heading`` is the
direction of that segment. ``pose_at(lane, s, d)`` is the inverse on the lane's
segments. The straight road is ``Lanes.from_road``: one two-point line per lane along
``+x``, where ``d = y - lane_centre_y`` and ``s = x - x_min`` (jittable, a capacity of
slots with the lane count as data).

The world's traffic keeps its lane and finds its leader in these coordinates
(``jaxav.sim.traffic``), the scenario sampler places vehicles by them, and the planner's
stop manoeuvre steers back to a lane's centre line with them.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxav.datatypes.road import Road


class LaneError(ValueError):
    """Lanes that cannot be built (fewer than two distinct points, a width that is not positive)."""


@struct.dataclass
class Lanes:
    """``L`` lane centre lines of up to ``P`` points each (a shorter one repeats its last
    point: its padding segments have zero length and are never nearest)."""

    points: jax.Array  # [L, P, 2] m
    arc: jax.Array  # [L, P] m, arc length from the first point (s of each point)
    width: jax.Array  # [L] m
    valid: jax.Array  # [L] bool

    @classmethod
    def from_road(cls, road: Road, capacity: int) -> "Lanes":
        """The straight road's lanes, ``capacity`` slots (at least ``road.num_lanes``;
        the rest masked): centre lines along ``+x`` from ``x_min`` to ``x_max``.
        Jittable: the lane count is data."""
        y = road.lane_center(jnp.arange(capacity))
        x = jnp.stack([road.x_min, road.x_max])
        points = jnp.stack([jnp.broadcast_to(x, (capacity, 2)), jnp.broadcast_to(y[:, None], (capacity, 2))], -1)
        arc = jnp.broadcast_to(jnp.stack([0.0, road.x_max - road.x_min]), (capacity, 2))
        return cls(points=points.astype(jnp.float32), arc=arc.astype(jnp.float32),
                   width=jnp.full(capacity, road.lane_width, jnp.float32), valid=jnp.arange(capacity) < road.num_lanes)

    @classmethod
    def from_polylines(cls, polylines, widths, capacity: int | None = None, max_points: int | None = None,
                       where: str = "lanes") -> "Lanes":
        """Host-side: lanes from polylines (sequences of ``(x, y)``) and widths, padded to
        ``capacity`` lanes of ``max_points`` points; repeated consecutive points are
        dropped. Raises ``LaneError`` naming ``where[i]``."""
        lines = []
        for i, (line, width) in enumerate(zip(polylines, widths)):
            p = np.asarray(line, np.float64)
            if p.ndim != 2 or p.shape[-1] != 2 or not np.isfinite(p).all():
                raise LaneError(f"{where}[{i}].centre = {np.asarray(line).tolist()} must be a list of finite (x, y)")
            p = p[np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=-1) > 1e-9])]
            if len(p) < 2:
                raise LaneError(f"{where}[{i}].centre = {np.asarray(line).tolist()} needs two distinct points")
            if not (np.isfinite(width) and width > 0):
                raise LaneError(f"{where}[{i}].width = {width!r} must be positive")
            lines.append(p)
        k = len(lines) if capacity is None else capacity
        m = max([2] + [len(p) for p in lines]) if max_points is None else max_points
        if len(lines) > k or any(len(p) > m for p in lines):
            raise LaneError(f"{where}: {len(lines)} lanes exceed the capacity of {k} lanes of {m} points")
        points, arc = np.zeros((k, m, 2)), np.zeros((k, m))
        width, valid = np.ones(k), np.zeros(k, bool)
        for i, p in enumerate(lines):
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=-1))])
            points[i, :len(p)], points[i, len(p):] = p, p[-1]
            arc[i, :len(p)], arc[i, len(p):] = s, s[-1]
            width[i], valid[i] = widths[i], True
        return cls(points=jnp.asarray(points, jnp.float32), arc=jnp.asarray(arc, jnp.float32),
                   width=jnp.asarray(width, jnp.float32), valid=jnp.asarray(valid))

    @property
    def length(self) -> jax.Array:
        """``[L]`` m: each lane's arc length."""
        return self.arc[..., -1]

    @functools.partial(jax.jit, inline=True)
    def frenet(self, xy: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``s [L]``, ``d [L]`` and ``heading [L]`` of the point ``xy [2]`` on every lane
        (``_frenet`` on each)."""
        return jax.vmap(_frenet, (0, 0, None))(self.points, self.arc, xy)

    @functools.partial(jax.jit, inline=True)
    def frenet_on(self, lane: jax.Array, xy: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``s []``, ``d []`` and ``heading []`` of the point ``xy [2]`` on lane ``lane`` alone."""
        return _frenet(self.points[lane], self.arc[lane], xy)

    @functools.partial(jax.jit, inline=True)
    def nearest(self, xy: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """``lane []`` int32, ``s``, ``d`` and ``heading`` (``[]`` each): the valid lane whose
        centre line is nearest the point ``xy [2]`` and its Frenet coordinates."""
        s, d, heading = self.frenet(xy)
        lane = jnp.argmin(jnp.where(self.valid, jnp.abs(d), jnp.inf)).astype(jnp.int32)
        return lane, s[lane], d[lane], heading[lane]

    @functools.partial(jax.jit, inline=True)
    def pose_at(self, lane: jax.Array, s: jax.Array, d: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``xy [2]`` and ``heading []`` of the point at arc length ``s`` and offset ``d``
        (left positive) on lane ``lane``; before its start and past its end the lane goes
        on straight along its first and last segment."""
        arc, points = self.arc[lane], self.points[lane]
        last = jnp.maximum(jnp.searchsorted(arc, arc[-1], side="left") - 1, 0)  # the last segment before padding
        i = jnp.clip(jnp.searchsorted(arc, s, side="right") - 1, 0, last)
        seg, span = points[i + 1] - points[i], arc[i + 1] - arc[i]
        u = seg / jnp.maximum(span, 1e-12)
        xy = points[i] + (s - arc[i]) * u + d * jnp.stack([-u[1], u[0]])
        return xy, jnp.arctan2(u[1], u[0])


def lane_direction(points: jax.Array, arc: jax.Array, xy: jax.Array
                   ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """``s``, ``d`` and the unit direction ``ux, uy`` (``[]`` each) of ``xy [2]`` on one lane
    ``points [P, 2]``, ``arc [P]``: the arc length of its nearest point on the centre line,
    the distance from that point signed by the side (left positive: the cross product of
    the segment's direction with the offset), and the segment's direction. Before the
    first point and past the last the line goes on straight (``s`` below 0 or above the
    length, ``d`` the offset from that extension), as ``pose_at`` has it. (No arctangent:
    the planner's stop steers with it in its inner loop; so does the closed form of a lane
    of one segment, the straight road's, which needs no search.)"""
    if points.shape[0] == 2:
        seg = points[1] - points[0]
        norm = jnp.sqrt(jnp.maximum(jnp.sum(seg**2), 1e-24))
        ux, uy = seg[0] / norm, seg[1] / norm
        rx, ry = xy[0] - points[0, 0], xy[1] - points[0, 1]
        return arc[0] + ux * rx + uy * ry, ux * ry - uy * rx, ux, uy
    a, b = points[:-1], points[1:]  # [P - 1, 2]
    seg = b - a
    length2 = jnp.sum(seg**2, -1)
    real = length2 > 1e-12
    t_free = jnp.sum((xy - a) * seg, -1) / jnp.maximum(length2, 1e-12)
    inner = jnp.clip(t_free, 0.0, 1.0)
    dist2 = jnp.where(real, jnp.sum((xy - a - inner[..., None] * seg) ** 2, -1), jnp.inf)
    best = jnp.argmin(dist2)  # the nearest segment
    last = jnp.maximum(jnp.sum(real) - 1, 0)  # the last segment before the padding
    # The first segment extends backwards, the last onwards.
    t = jnp.clip(t_free[best], jnp.where(best == 0, -jnp.inf, 0.0), jnp.where(best == last, jnp.inf, 1.0))
    dx, dy, ax, ay = seg[best, 0], seg[best, 1], a[best, 0], a[best, 1]
    norm = jnp.sqrt(jnp.maximum(dx * dx + dy * dy, 1e-24))
    ux, uy = dx / norm, dy / norm
    s = arc[best] + t * norm
    rx, ry = xy[0] - ax - t * dx, xy[1] - ay - t * dy  # from the nearest point (a vertex, past a segment's end)
    side = jnp.where(ux * ry - uy * rx >= 0.0, 1.0, -1.0)
    return s, side * jnp.sqrt(rx * rx + ry * ry), ux, uy


def _frenet(points: jax.Array, arc: jax.Array, xy: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``s``, ``d`` and ``heading`` of ``xy [2]`` on one lane (``lane_direction``)."""
    s, d, ux, uy = lane_direction(points, arc, xy)
    return s, d, jnp.arctan2(uy, ux)
