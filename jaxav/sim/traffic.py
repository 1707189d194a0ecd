"""Motion of the other vehicles: lane keeping at a set speed with headway (IDM), or
constant velocity.

The leader of a vehicle is the nearest valid vehicle (or the ego) ahead of it whose
lateral extent overlaps its own, so that an ego changing lanes is respected as soon
as it enters the lane.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flax import struct


@struct.dataclass
class Vehicles:
    """Other road users, struct-of-arrays over a fixed capacity ``V``."""

    boxes: jax.Array  # [V, 7] world frame (x, y, z, l, w, h, yaw), z at the box centre
    speed: jax.Array  # [V] m/s along the heading
    desired_speed: jax.Array  # [V] m/s set speed of the lane-keeping controller
    lane: jax.Array  # [V] int32 lane index
    lane_y: jax.Array  # [V] m, lateral position of the lane centre that lane keeping tracks
    stopped: jax.Array  # [V] bool, parked or stopped (desired speed 0)
    valid: jax.Array  # [V] bool


@dataclasses.dataclass(frozen=True)
class TrafficConfig:
    """Intelligent Driver Model parameters (Treiber et al. 2000)."""

    model: str = "idm"  # "idm" or "constant_velocity"
    time_headway: float = 1.5  # s
    min_gap: float = 2.0  # m, jam distance s0
    max_accel: float = 1.5  # m/s^2
    comfort_decel: float = 2.0  # m/s^2
    max_decel: float = 8.0  # m/s^2, physical braking limit
    exponent: float = 4.0
    lateral_margin: float = 0.2  # m added to the half widths in the leader test
    lane_keeping_preview: float = 2.0  # s, look-ahead time of the lane-keeping heading law
    lane_keeping_tau: float = 0.5  # s, time constant of the heading response


def _gap_to_leader(
    boxes: jax.Array, others: jax.Array, others_speed: jax.Array, others_valid: jax.Array, cfg: TrafficConfig
) -> tuple[jax.Array, jax.Array]:
    """Bumper-to-bumper gap ``[V]`` and speed ``[V]`` of each vehicle's leader among
    ``others`` ``[M, 7]``; the gap is +inf where there is none. Headings are taken as +x
    (yaw noise is small)."""
    dx = others[None, :, 0] - boxes[:, None, 0]  # [V, M]
    dy = jnp.abs(others[None, :, 1] - boxes[:, None, 1])
    lateral = dy < 0.5 * (others[None, :, 4] + boxes[:, None, 4]) + cfg.lateral_margin
    ahead = (dx > 0) & lateral & others_valid[None, :]
    gap = dx - 0.5 * (others[None, :, 3] + boxes[:, None, 3])
    gap = jnp.where(ahead, gap, jnp.inf)
    leader = jnp.argmin(gap, axis=1)
    return jnp.min(gap, axis=1), others_speed[leader]


def idm_acceleration(speed, desired, gap, leader_speed, cfg: TrafficConfig) -> jax.Array:
    """IDM: ``a = a_max (1 - (v/v0)^delta - (s*/s)^2)``,
    ``s* = s0 + v T + v (v - v_lead) / (2 sqrt(a_max b))``."""
    free = 1.0 - (speed / jnp.maximum(desired, 0.1)) ** cfg.exponent
    s_star = cfg.min_gap + jnp.maximum(
        0.0, speed * cfg.time_headway
        + speed * (speed - leader_speed) / (2.0 * jnp.sqrt(cfg.max_accel * cfg.comfort_decel))
    )
    interaction = (s_star / jnp.maximum(gap, 0.1)) ** 2
    accel = cfg.max_accel * (free - jnp.where(jnp.isfinite(gap), interaction, 0.0))
    # A stopped vehicle (desired speed 0) holds still instead of reversing.
    accel = jnp.where(desired <= 0.0, -cfg.max_decel, accel)
    return jnp.clip(accel, -cfg.max_decel, cfg.max_accel)


def _leaders(vehicles: Vehicles, ego_box: jax.Array, ego_speed: jax.Array, cfg: TrafficConfig):
    """Gap and speed of each vehicle's leader, the ego included among the candidates.
    The ego may be yawed across the lanes: it enters the test as its axis-aligned
    bounding box, moving at its speed along the road (``v cos yaw``)."""
    c, s = jnp.abs(jnp.cos(ego_box[6])), jnp.abs(jnp.sin(ego_box[6]))
    l, w = ego_box[3], ego_box[4]
    ego_aabb = ego_box.at[3].set(l * c + w * s).at[4].set(l * s + w * c).at[6].set(0.0)
    others = jnp.concatenate([vehicles.boxes, ego_aabb[None]], 0)
    others_speed = jnp.concatenate([vehicles.speed, (ego_speed * jnp.cos(ego_box[6]))[None]])
    others_valid = jnp.concatenate([vehicles.valid, jnp.array([True])])
    return _gap_to_leader(vehicles.boxes, others, others_speed, others_valid, cfg)


def initial_speeds(vehicles: Vehicles, ego_box: jax.Array, ego_speed: jax.Array, cfg: TrafficConfig) -> jax.Array:
    """Starting speeds ``[V]`` consistent with the headway: the desired speed, capped at
    ``v_lead + (gap - s0) / T`` so that no vehicle starts closing in on a nearer leader
    than it can brake for (leaders are taken at their desired speed)."""
    leading = vehicles.replace(speed=vehicles.desired_speed)
    gap, leader_speed = _leaders(leading, ego_box, ego_speed, cfg)
    cap = leader_speed + jnp.maximum(gap - cfg.min_gap, 0.0) / cfg.time_headway
    return jnp.minimum(vehicles.desired_speed, cap)


def step(vehicles: Vehicles, ego_box: jax.Array, ego_speed: jax.Array, dt: float, cfg: TrafficConfig) -> Vehicles:
    """Advances every vehicle by ``dt`` seconds along its heading.

    Args:
      vehicles: the traffic (capacity ``V``).
      ego_box: ``[7]`` the ego box, a possible leader.
      ego_speed: ``[]`` the ego speed.
    """
    if cfg.model == "constant_velocity":
        speed = vehicles.speed
    elif cfg.model == "idm":
        gap, leader_speed = _leaders(vehicles, ego_box, ego_speed, cfg)
        accel = idm_acceleration(vehicles.speed, vehicles.desired_speed, gap, leader_speed, cfg)
        speed = jnp.maximum(vehicles.speed + accel * dt, 0.0)
    else:
        raise ValueError(f"TrafficConfig.model: unknown traffic model {cfg.model!r}; use 'idm' or 'constant_velocity'")
    mean_speed = 0.5 * (vehicles.speed + speed)
    heading = _lane_keeping_heading(vehicles, dt, cfg)
    boxes = vehicles.boxes.at[:, 0].add(mean_speed * jnp.cos(heading) * dt).at[:, 1].add(mean_speed * jnp.sin(heading) * dt)
    return vehicles.replace(boxes=boxes.at[:, 6].set(heading), speed=speed)


def _lane_keeping_heading(vehicles: Vehicles, dt: float, cfg: TrafficConfig) -> jax.Array:
    """Heading ``[V]`` after one step of lane keeping: the yaw relaxes (time constant
    ``tau``) towards the direction of a point on the lane centre ``preview`` seconds
    ahead. Constant-velocity traffic keeps its heading."""
    yaw = vehicles.boxes[:, 6]
    if cfg.model == "constant_velocity":
        return yaw
    lookahead = jnp.maximum(vehicles.speed * cfg.lane_keeping_preview, 5.0)
    target = jnp.arctan2(vehicles.lane_y - vehicles.boxes[:, 1], lookahead)
    return yaw + (target - yaw) * jnp.minimum(1.0, dt / cfg.lane_keeping_tau)
