"""Planner inputs and outputs as fixed-shape pytrees: obstacle beliefs, the planning
problem, the returned path and the plan result. The tree is in ``tree.py``."""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from jaxav.planning.tree import Tree
from jaxav.sim.scenario import Road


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

    def boxes(self, time: jax.Array | float = 0.0) -> jax.Array:
        """Nominal BEV boxes ``[K, 7]`` moved with their velocity to ``time`` (z = 0, h = 1)."""
        centre = self.centre + self.velocity * time
        k = self.yaw.shape[-1]
        zeros, ones = jnp.zeros((k,)), jnp.ones((k,))
        return jnp.stack([centre[:, 0], centre[:, 1], zeros, 2 * self.half_extent[:, 0],
                          2 * self.half_extent[:, 1], ones, self.yaw], -1)


@struct.dataclass
class Problem:
    """One planning problem: the ego belief, the goal, the road and the obstacles."""

    ego_state: jax.Array  # [4] (x, y, yaw, v), mean
    ego_cov: jax.Array  # [3, 3] pose covariance
    ego_half_extent: jax.Array  # [2] m, (l/2, w/2)
    goal: jax.Array  # [2] m, goal position (heading free)
    goal_radius: jax.Array  # [] m
    road: Road
    obstacles: ObstacleBelief


@struct.dataclass
class Path:
    """A root-to-leaf path of the tree, ``P`` waypoints at most, one per 0.1 s step."""

    states: jax.Array  # [P, 4] (x, y, yaw, v), zeros where not valid
    covs: jax.Array  # [P, 3, 3] pose covariance
    risk: jax.Array  # [P] chance-constraint value of each waypoint (Eq. 22)
    time: jax.Array  # [P] s since the plan started
    valid: jax.Array  # [P] bool, a prefix

    @property
    def length(self) -> jax.Array:
        return jnp.sum(self.valid, -1)

    def nearest(self, position: jax.Array) -> jax.Array:
        """``[]`` int: index of the valid waypoint nearest to ``position [2]`` (0 without any)."""
        return jnp.argmin(jnp.where(self.valid, jnp.sum((self.states[:, :2] - position) ** 2, -1), jnp.inf))

    @classmethod
    def empty(cls, max_len: int) -> "Path":
        """A path without waypoints (e.g. the "previous path" of a first replanning cycle)."""
        return cls(states=jnp.zeros((max_len, 4)), covs=jnp.zeros((max_len, 3, 3)), risk=jnp.zeros(max_len),
                   time=jnp.zeros(max_len), valid=jnp.zeros(max_len, bool))


@struct.dataclass
class PlanStats:
    """Counters of one plan, for the benchmark (padding waste) and debugging."""

    iterations: jax.Array  # [] int32, samples processed
    goal_nodes: jax.Array  # [] int32, nodes inside the goal region
    lane_steps: jax.Array  # [] int32, steps evaluated: lanes x steps run, stopped lanes included
    live_steps: jax.Array  # [] int32, steps evaluated for lanes still running (kept, or the infeasible last one)


@struct.dataclass
class PlanResult:
    """Output of ``plan(key, problem)`` (Alg. 3)."""

    REACHED: ClassVar[int] = 0  # the path ends inside the goal region
    FALLBACK: ClassVar[int] = 1  # no path reached the goal; the path ends at the best node
    START_INFEASIBLE: ClassVar[int] = 2  # the start violates road, collision or chance constraint
    INVALID_INPUT: ClassVar[int] = 3  # non-finite input or goal outside the road; empty path

    path: Path
    status: jax.Array  # [] int32, one of the constants above
    cost_ub: jax.Array  # [] C_UB of the selected path (Eq. 26); inf unless REACHED
    reused_previous: jax.Array  # [] bool, Alg. 2 kept the previous path (always False from plan)
    tree: Tree
    stats: PlanStats
