"""What perception believes about the obstacles, as the planner reads it: the
``ObstacleBelief`` pytree (world frame, fixed capacity, a ``valid`` mask), and the two
ways to fill one without a detector (``belief_from_boxes``: true boxes with a given
uncertainty) or to pack a larger one (``pack_nearest``)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ObstacleBelief:
    """What perception believes about up to ``K`` obstacles (world frame, time 0).

    ``position_cov`` is the covariance of the centre (Eq. 12-13: ``R diag(sigma_lon^2,
    sigma_lat^2) R^T``). ``extent_std`` holds the extent and orientation terms of Eq. 14,
    ``(Delta_a, Delta_b)``: the standard deviation of the box boundary along the box's
    own longitudinal and lateral axes from the size and heading variances. The planner
    uses ``S_j = position_cov + R diag(extent_std^2) R^T`` (``risk.obstacle_covariance``),
    which is ``jaxav.perception.uncertainty.spatial_uncertainty(...).cov``; a belief with
    that covariance as ``position_cov`` and zero ``extent_std`` is equivalent.
    """

    centre: jax.Array  # [K, 2] m, mean box centre
    half_extent: jax.Array  # [K, 2] m, nominal (l/2, w/2)
    yaw: jax.Array  # [K] rad
    velocity: jax.Array  # [K, 2] m/s, predicted (constant over the plan)
    position_cov: jax.Array  # [K, 2, 2] m^2
    extent_std: jax.Array  # [K, 2] m, (longitudinal, lateral) in the box frame
    existence: jax.Array  # [K] existence (class) score in [0, 1]
    entropy: jax.Array  # [K] nats, predictive entropy (Eq. 8)
    mutual_info: jax.Array  # [K] nats, mutual information (Eq. 9)
    valid: jax.Array  # [K] bool
    age: jax.Array  # [K] s since the obstacle was last perceived (0: in the current frame; a remembered belief)
    tracked: jax.Array  # [K] s from the first frame that perceived it to the last (0: seen once; a coast keeps it)

    def boxes(self, time: jax.Array | float = 0.0) -> jax.Array:
        """Nominal BEV boxes ``[K, 7]`` moved with their velocity for ``time`` s (``[]``, or
        ``[K]`` per obstacle; z = 0, h = 1)."""
        centre = self.centre + self.velocity * jnp.asarray(time)[..., None]
        k = self.yaw.shape[-1]
        zeros, ones = jnp.zeros((k,)), jnp.ones((k,))
        return jnp.stack([centre[:, 0], centre[:, 1], zeros, 2 * self.half_extent[:, 0],
                          2 * self.half_extent[:, 1], ones, self.yaw], -1)


def pack_nearest(belief: ObstacleBelief, capacity: int, nearest_to: jnp.ndarray | None = None) -> ObstacleBelief:
    """The valid obstacles of ``belief [V]`` packed first into ``capacity`` slots,
    nearest to the point ``nearest_to [2]`` first when given, else in slot order;
    beyond ``capacity`` valid obstacles the farthest (or later) ones are dropped.
    Padding slots are zeros and not valid."""
    v = belief.valid.shape[0]
    distance = 0.0 if nearest_to is None else jnp.linalg.norm(belief.centre - nearest_to, axis=-1)
    order = jnp.argsort(jnp.where(belief.valid, distance, jnp.inf), stable=True)[:capacity]
    pad = max(capacity - v, 0)

    def pack(x):  # [V, ...] -> [capacity, ...]
        x = x[order]
        return jnp.concatenate([x, jnp.zeros((pad,) + x.shape[1:], x.dtype)]) if pad else x

    return jax.tree.map(pack, belief)


@functools.partial(jax.jit, static_argnames="capacity", inline=True)
def belief_from_boxes(
    boxes: jnp.ndarray, speed: jnp.ndarray, valid: jnp.ndarray, capacity: int,
    position_std: jnp.ndarray | float = 0.3, extent_std: jnp.ndarray | float = 0.1,
    nearest_to: jnp.ndarray | None = None,
) -> ObstacleBelief:
    """Obstacle beliefs centred on the boxes ``[V, 7]`` moving at ``speed [V]`` along
    their heading, packed into ``capacity`` slots by ``pack_nearest``, with isotropic
    position standard deviation ``position_std`` and boundary standard deviation
    ``extent_std`` (scalars or ``[V]``), existence 1, entropy and MI 0."""
    v = boxes.shape[0]
    boxes = jnp.asarray(boxes, jnp.float32)
    yaw = boxes[:, 6]
    pos_std = jnp.broadcast_to(jnp.asarray(position_std, jnp.float32), (v,))
    ext_std = jnp.broadcast_to(jnp.asarray(extent_std, jnp.float32), (v,))
    belief = ObstacleBelief(
        centre=boxes[:, :2],
        half_extent=0.5 * boxes[:, 3:5],
        yaw=yaw,
        velocity=jnp.asarray(speed, jnp.float32)[:, None] * jnp.stack([jnp.cos(yaw), jnp.sin(yaw)], -1),
        position_cov=pos_std[:, None, None] ** 2 * jnp.eye(2),
        extent_std=jnp.stack([ext_std, ext_std], -1),
        existence=jnp.ones(v),
        entropy=jnp.zeros(v),
        mutual_info=jnp.zeros(v),
        valid=jnp.asarray(valid, bool),
        age=jnp.zeros(v),
        tracked=jnp.zeros(v),
    )
    return pack_nearest(belief, capacity, nearest_to)
