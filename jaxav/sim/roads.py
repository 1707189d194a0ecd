"""The roads of the scenario families: lane centre lines (``Lanes``) and the drivable area
(``DrivableArea``) of one road, built in JAX (jittable, vmappable over a random radius).

*Curve* (``curve``): every road is the straight road of ``ScenarioConfig`` (``num_lanes`` lanes of
``lane_width``, from ``-road_behind`` to ``road_ahead`` along its length, ``y = 0`` at its
right edge) bent along a circle of signed curvature ``k`` (left turns positive): the
point ``(u, y)`` of the straight road lies at

    ``p(u, y) = (sin(k u) (1/k - y), 1/k - cos(k u) (1/k - y))``, heading ``k u``,

so that ``k = 0`` is the straight road itself and the ego's start ``(0, y)`` is the same
pose on every road. The bend is sampled at vertices at most ``curve_segment`` m apart
(one of them at ``u = 0``): the road IS that polygon strip, its lanes the polylines
through the same vertices (a chord's sagitta is ``segment^2 / 8 R``, 8 cm at 10 m and R =
150 m), so the area, the lanes and the world agree exactly.

The area is the road's bounding box less ``2 N + 2`` convex keep-out quadrilaterals: per
segment one beyond each edge between the two vertices' normals (they meet at the
circle's centre on the inner side, which makes that one a triangle; on the outer side
and on a straight road they reach past the box), and one beyond each end of the road.
The quadrilaterals and the road's own segments tile the plane while the road turns by
less than pi (``ScenarioConfig`` keeps it below pi / 2).

*Merge* (``merge``): the straight road whose rightmost lane (lane 0, the on-ramp) ends:
from ``u = start`` its right edge tapers in a straight line onto the next lane's edge
at ``u = start + length``, and its centre line with it onto lane 1's, which it then
follows. The area is the straight road's rectangle less one convex keep-out
quadrilateral beyond the taper.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxav.datatypes import DrivableArea, LaneError, Lanes


def vertex_u(road_behind: float, road_ahead: float, segment: float) -> np.ndarray:
    """``[N + 1]`` the positions ``u`` along the straight road of the bend's vertices, at
    most ``segment`` m apart, one at ``u = 0`` (the ego's start)."""
    behind, ahead = max(1, math.ceil(road_behind / segment)), max(1, math.ceil(road_ahead / segment))
    return np.concatenate([np.linspace(-road_behind, 0.0, behind + 1), np.linspace(0.0, road_ahead, ahead + 1)[1:]])


def bend(u: jax.Array, y: jax.Array, curvature: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``xy [..., 2]`` and heading ``[...]`` of the straight road's point ``(u, y)`` on the
    road bent with ``curvature`` (module docstring), written with ``sinc`` so that a
    curvature of 0 is exact."""
    turn = curvature * u
    along = u * jnp.sinc(turn / jnp.pi)  # sin(k u) / k
    across = u * jnp.sin(0.5 * turn) * jnp.sinc(0.5 * turn / jnp.pi)  # (1 - cos(k u)) / k
    x = along - y * jnp.sin(turn)
    return jnp.stack([x, across + y * jnp.cos(turn)], -1), turn


def curve(u: np.ndarray, num_lanes: int, lane_width: float, curvature: jax.Array) -> tuple[Lanes, DrivableArea]:
    """The lanes (``num_lanes`` polylines through the vertices ``u [N + 1]``) and the
    drivable area of the road bent with ``curvature`` (module docstring)."""
    width = num_lanes * lane_width
    far = 2.0 * (float(u[-1] - u[0]) + width)  # past the bounding box from anywhere on the road
    u = jnp.asarray(u, jnp.float32)
    centre_y = (jnp.arange(num_lanes, dtype=jnp.float32) + 0.5) * lane_width
    points, _ = bend(u[None, :], centre_y[:, None], curvature)  # [L, N + 1, 2]
    arc = jnp.concatenate([jnp.zeros((num_lanes, 1)),
                           jnp.cumsum(jnp.sqrt(jnp.sum(jnp.diff(points, axis=1) ** 2, -1)), 1)], 1)
    lanes = Lanes(points=points, arc=arc, width=jnp.full(num_lanes, lane_width, jnp.float32),
                  valid=jnp.ones(num_lanes, bool))

    right, heading = bend(u, jnp.zeros_like(u), curvature)  # [N + 1, 2] the edge y = 0
    left, _ = bend(u, jnp.full_like(u, width), curvature)  # the edge y = width
    normal = jnp.stack([-jnp.sin(heading), jnp.cos(heading)], -1)  # [N + 1, 2] to the left
    tangent = jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    centre_y_signed = 1.0 / curvature  # lateral position of the circle's centre (inf when straight)

    def beyond(edge, side, edge_y):  # [N, 4, 2]: per segment, the quad beyond the edge, to the centre at most
        to_centre = jnp.abs(centre_y_signed - edge_y)
        at_centre = (side * (centre_y_signed - edge_y) > 0.0) & (to_centre < far)
        out = jnp.where(at_centre, jnp.stack([0.0, centre_y_signed]), edge + side * far * normal)
        return jnp.stack([edge[:-1], edge[1:], out[1:], out[:-1]], 1)

    def cap(i, back):  # [1, 4, 2]: the rectangle beyond the road's end at vertex i
        a, b = right[i] - far * normal[i], left[i] + far * normal[i]
        t = -far * tangent[i] if back else far * tangent[i]
        return jnp.stack([a, b, b + t, a + t])[None]

    quads = jnp.concatenate([beyond(right, -1.0, 0.0), beyond(left, 1.0, width), cap(0, True), cap(-1, False)])
    road = jnp.concatenate([right, left])
    bounds = jnp.concatenate([jnp.min(road, 0), jnp.max(road, 0)])
    return lanes, DrivableArea.from_convex(bounds, quads, jnp.ones(quads.shape[0], bool))


def curvature_of(key: jax.Array, radius: tuple[float, float]) -> jax.Array:
    """``[]`` 1/m: a curvature of random sign whose radius is uniform in ``radius``."""
    k_sign, k_radius = jax.random.split(key)
    r = jax.random.uniform(k_radius, (), minval=radius[0], maxval=radius[1])
    return jnp.where(jax.random.bernoulli(k_sign), 1.0, -1.0) / r


def merge(num_lanes: int, lane_width: float, road_behind: float, road_ahead: float, start: float, length: float
          ) -> tuple[Lanes, DrivableArea]:
    """The lanes and the drivable area of the straight road of ``num_lanes`` lanes of
    ``lane_width`` from ``-road_behind`` to ``road_ahead`` (static: built on the host)
    whose lane 0 ends in a taper from ``u = start`` to ``start + length`` (module
    docstring)."""
    w, n = lane_width, num_lanes
    x0, x1, end = -road_behind, road_ahead, start + length
    ramp = [(x0, 0.5 * w), (start, 0.5 * w), (end, 1.5 * w), (x1, 1.5 * w)]
    lines = [ramp] + [[(x0, (i + 0.5) * w), (x1, (i + 0.5) * w)] for i in range(1, n)]
    far = x1 + (x1 - x0)
    taper = [(start, 0.0), (far, 0.0), (far, w), (end, w)]
    return (Lanes.from_polylines(lines, [w] * n, max_points=4),
            DrivableArea.from_polygons([x0, 0.0, x1, n * w], [taper], where="merge taper"))


@dataclasses.dataclass(frozen=True)
class Junction:
    """A four-way junction built on the host (``intersection``): its lanes, drivable area
    and, per lane, the signal group, stop line and exit from the junction (arc lengths)."""

    lanes: Lanes
    area: DrivableArea
    group: np.ndarray  # [L] int32, signal group (0: main road, 1: cross road)
    stop_s: np.ndarray  # [L] m, arc length of the stop line
    exit_s: np.ndarray  # [L] m, arc length where the lane's centre line leaves the junction (and its chamfers)
    walls: tuple[int, int]  # keep-out slots of the stop lines of groups 0 and 1 (masked in ``area``)
    turns: tuple[tuple[int, int], ...]  # (turning route, the lane whose approach it shares) per route


def _fillet(corner: tuple[float, float], into: tuple[float, float], out: tuple[float, float], radius: float,
            segments: int) -> list[tuple[float, float]]:
    """Points of the quarter circle of ``radius`` that joins a line arriving at ``corner``
    along the unit direction ``into`` to one leaving it along ``out`` (perpendicular)."""
    (cx, cy), (ix, iy), (ox, oy) = corner, into, out
    centre = np.array([cx - radius * ix + radius * ox, cy - radius * iy + radius * oy])
    start = np.array([cx - radius * ix, cy - radius * iy]) - centre
    turn = 1.0 if ix * oy - iy * ox > 0.0 else -1.0  # left turns counter-clockwise
    angles = np.arctan2(start[1], start[0]) + turn * np.linspace(0.0, 0.5 * np.pi, segments + 1)
    return [(float(centre[0] + radius * np.cos(a)), float(centre[1] + radius * np.sin(a))) for a in angles]


def _crossing_s(line: list[tuple[float, float]], axis: int, value: float) -> float:
    """Arc length where the polyline ``line`` first reaches coordinate ``axis`` = ``value``."""
    p = np.asarray(line)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=-1))])
    for i in range(len(p) - 1):
        a, b = p[i, axis], p[i + 1, axis]
        if (a - value) * (b - value) <= 0.0 and a != b:
            return float(s[i] + (value - a) / (b - a) * (s[i + 1] - s[i]))
    raise LaneError(f"intersection lane {np.asarray(line).tolist()} does not reach {'xy'[axis]} = {value} "
                    "(a stop line or the junction's edge): setback, cross_length or road_behind too short")


def intersection(num_lanes: int, lane_width: float, road_behind: float, road_ahead: float, centre_x: float,
                 cross_lanes: int, cross_length: float, chamfer: float, turn_radius: float, setback: float
                 ) -> Junction:
    """The straight road (``num_lanes`` lanes along ``+x`` from ``-road_behind`` to
    ``road_ahead``) crossed at ``x = centre_x`` by a one-way road of ``cross_lanes``
    lanes along ``+y``, ``cross_length`` m beyond either edge of the main road; corners
    cut by ``chamfer`` m. Lanes: the main road's (``0 .. num_lanes - 1``), the cross
    road's (lane 0 its rightmost, at the east), then two turning routes of
    ``turn_radius`` (a quarter circle of 6 chords): the main road's left lane turning
    left into the cross road's left lane, and the cross road's right lane turning right
    into the main road's lane 0. The area is the bounding box less the four corners
    (convex pentagons), then two masked walls 1 m deep beyond each group's stop line,
    ``setback`` m before the junction (``jaxav.sim.signals``)."""
    w, n, m = lane_width, num_lanes, cross_lanes
    width, cross = n * w, m * w
    west, east = centre_x - 0.5 * cross, centre_x + 0.5 * cross
    x0, x1, y0, y1 = -road_behind, road_ahead, -cross_length, width + cross_length
    main = [[(x0, (i + 0.5) * w), (x1, (i + 0.5) * w)] for i in range(n)]
    cross_x = [east - (j + 0.5) * w for j in range(m)]
    cross_lines = [[(x, y0), (x, y1)] for x in cross_x]
    top, left_x = (n - 0.5) * w, cross_x[-1]
    left = [main[-1][0]] + _fillet((left_x, top), (1.0, 0.0), (0.0, 1.0), turn_radius, 6) + [(left_x, y1)]
    right = [cross_lines[0][0]] + _fillet((cross_x[0], 0.5 * w), (0.0, 1.0), (1.0, 0.0), turn_radius, 6) + [
        (x1, 0.5 * w)]
    lines = main + cross_lines + [left, right]
    lanes = Lanes.from_polylines(lines, [w] * len(lines), where="intersection lanes")
    c, far_x0, far_x1, far_y0, far_y1 = chamfer, x0 - 1.0, x1 + 1.0, y0 - 1.0, y1 + 1.0
    corners = [
        [(far_x0, far_y0), (west, far_y0), (west, -c), (west - c, 0.0), (far_x0, 0.0)],  # south-west
        [(far_x0, width), (west - c, width), (west, width + c), (west, far_y1), (far_x0, far_y1)],  # north-west
        [(east, far_y0), (far_x1, far_y0), (far_x1, 0.0), (east + c, 0.0), (east, -c)],  # south-east
        [(east, width + c), (east + c, width), (far_x1, width), (far_x1, far_y1), (east, far_y1)],  # north-east
    ]
    stop_x, stop_y = west - setback, -setback
    walls = [[(stop_x, -c - 1.0), (stop_x + 1.0, -c - 1.0), (stop_x + 1.0, width + c + 1.0), (stop_x, width + c + 1.0)],
             [(west - c - 1.0, stop_y), (east + c + 1.0, stop_y), (east + c + 1.0, stop_y + 1.0),
              (west - c - 1.0, stop_y + 1.0)]]
    area = DrivableArea.from_polygons([x0, y0, x1, y1], corners + walls, where="intersection area")
    area = area.replace(valid=area.valid.at[4:].set(False))
    group = np.array([0] * n + [1] * m + [0, 1], np.int32)
    stop_s = np.array([_crossing_s(line, 0, stop_x) if g == 0 else _crossing_s(line, 1, stop_y)
                       for line, g in zip(lines, group)])
    exit_s = np.array([_crossing_s(line, 0, east) for line in main] + [_crossing_s(line, 1, width) for line in
                      cross_lines] + [_crossing_s(left, 1, width + c), _crossing_s(right, 0, east + c)])
    return Junction(lanes=lanes, area=area, group=group, stop_s=stop_s, exit_s=exit_s, walls=(4, 5),
                    turns=((n + m, n - 1), (n + m + 1, n)))
