"""The road: a straight multi-lane strip along +x (world frame, y = 0 at the right edge)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Road:
    """A straight road along +x; lane boundaries as half-planes ``y >= 0``, ``y <= width``,
    its ends at ``x_min`` and ``x_max``."""

    lane_width: jax.Array  # [] m
    num_lanes: jax.Array  # [] int32
    x_min: jax.Array  # [] m
    x_max: jax.Array  # [] m

    @property
    def width(self) -> jax.Array:
        return self.lane_width * self.num_lanes

    def lane_center(self, lane: jax.Array) -> jax.Array:
        """``y`` of the centre line of ``lane`` (0 is the rightmost)."""
        return (lane + 0.5) * self.lane_width

    @functools.partial(jax.jit, inline=True)
    def contains(self, pose: jax.Array, half_extent: jax.Array) -> jax.Array:
        """``[]`` bool: the box of half-extents ``half_extent [2]`` at ``pose [3]`` lies
        within the road's half-planes ``0 <= y <= width`` and ``x_min <= x <= x_max``
        (all four corners)."""
        c, s = jnp.abs(jnp.cos(pose[2])), jnp.abs(jnp.sin(pose[2]))
        reach_x = half_extent[0] * c + half_extent[1] * s
        reach_y = half_extent[0] * s + half_extent[1] * c
        return ((pose[1] - reach_y >= 0.0) & (pose[1] + reach_y <= self.width)
                & (pose[0] - reach_x >= self.x_min) & (pose[0] + reach_x <= self.x_max))
