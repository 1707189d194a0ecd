"""Lane centre lines as polylines with arc-length (Frenet) coordinates, a fixed-shape pytree.

A lane is a polyline of up to ``P`` points with its width; ``L`` lanes with a valid
mask. A point's Frenet coordinates on a lane are ``s``, the arc length of its nearest
point on the centre line, and ``d``, its signed distance from it (left positive, the
world's ``y`` convention along a lane drawn towards ``+x``); ``heading`` is the
direction of that segment. ``pose_at(lane, s, d)`` is the inverse on the lane's
segments. The straight road is ``Lanes.from_road``: one two-point line per lane along
``+x``, where ``d = y - lane_centre_y`` and ``s = x - x_min`` (jittable, a capacity of
slots with the lane count as data).

This is the lane geometry the world's traffic, the scenario sampler and the planner's
stop manoeuvre are to follow on roads that are not straight (issue 15); today the map
file (``jaxav.planning.map_file``) reads it and the figures draw it.
"""

from __future__ import annotations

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

    def frenet(self, xy: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``s [L]``, ``d [L]`` and ``heading [L]`` of the point ``xy [2]`` on every lane:
        the arc length of its nearest point on the centre line (clamped to the line's
        ends), the distance from that point signed by the side (left positive: the
        cross product of the segment's direction with the offset), and the segment's
        direction."""
        a, b = self.points[:, :-1], self.points[:, 1:]  # [L, P - 1, 2]
        seg = b - a
        length2 = jnp.sum(seg**2, -1)
        t = jnp.clip(jnp.sum((xy - a) * seg, -1) / jnp.maximum(length2, 1e-12), 0.0, 1.0)
        dist2 = jnp.where(length2 > 1e-12, jnp.sum((xy - a - t[..., None] * seg) ** 2, -1), jnp.inf)
        best = jnp.argmin(dist2, -1)[:, None]  # [L, 1]: the nearest segment of each lane

        def take(x):  # [L, P - 1] -> [L]: the nearest segment's value
            return jnp.take_along_axis(x, best, 1)[:, 0]

        t, dx, dy, ax, ay = take(t), take(seg[..., 0]), take(seg[..., 1]), take(a[..., 0]), take(a[..., 1])
        norm = jnp.sqrt(jnp.maximum(dx * dx + dy * dy, 1e-24))
        ux, uy = dx / norm, dy / norm
        s = take(self.arc[:, :-1]) + t * norm
        rx, ry = xy[0] - ax - t * dx, xy[1] - ay - t * dy  # from the nearest point (a vertex, past a segment's end)
        side = jnp.where(ux * ry - uy * rx >= 0.0, 1.0, -1.0)
        return s, side * jnp.sqrt(rx * rx + ry * ry), jnp.arctan2(uy, ux)

    def pose_at(self, lane: jax.Array, s: jax.Array, d: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``xy [2]`` and ``heading []`` of the point at arc length ``s`` (clamped to the
        lane) and offset ``d`` (left positive) on lane ``lane``."""
        arc, points = self.arc[lane], self.points[lane]
        s = jnp.clip(s, 0.0, arc[-1])
        last = jnp.maximum(jnp.searchsorted(arc, arc[-1], side="left") - 1, 0)  # the last segment before padding
        i = jnp.clip(jnp.searchsorted(arc, s, side="right") - 1, 0, last)
        seg, span = points[i + 1] - points[i], arc[i + 1] - arc[i]
        u = seg / jnp.maximum(span, 1e-12)
        xy = points[i] + (s - arc[i]) * u + d * jnp.stack([-u[1], u[0]])
        return xy, jnp.arctan2(u[1], u[0])
