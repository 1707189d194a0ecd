"""The search tree: one dataclass of fixed arrays over a node budget ``N`` (mctx style).

The root sits in slot 0, parents are int indices (``Tree.NO_PARENT`` for the root),
and slots are allocated contiguously in insertion order, so the nodes ``[0,
num_nodes)`` are the tree. Every node is one 0.1 s step of a closed-loop extension
and is stored once: a branch's first node points to the node it was grown from, so
returned paths contain no duplicated branch points. When an insertion does not fit,
the nodes that do fit are kept (a prefix of every branch, since slots grow along a
branch) and ``overflow`` is set.
"""

from __future__ import annotations

import functools
from typing import ClassVar

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Tree:
    """Fixed-capacity RRT; every per-node field has leading size ``N``."""

    NO_PARENT: ClassVar[int] = -1

    state: jax.Array  # [N, 4] (x, y, yaw, v)
    cov: jax.Array  # [N, 3, 3] pose covariance (Eq. 17)
    time: jax.Array  # [N] s since the root
    risk: jax.Array  # [N] chance-constraint value (Eq. 22)
    risk_sum: jax.Array  # [N] sum of risk over the root-to-node path (for C_UB, Eq. 25)
    parent: jax.Array  # [N] int32 slot of the parent, NO_PARENT for the root and unused slots
    depth: jax.Array  # [N] int32 number of edges from the root
    at_goal: jax.Array  # [N] bool, inside the goal region
    num_nodes: jax.Array  # [] int32 slots in use
    overflow: jax.Array  # [] bool, some node did not fit

    @property
    def capacity(self) -> int:
        return self.parent.shape[-1]

    @property
    def valid(self) -> jax.Array:
        """``[N]`` bool: slots in use."""
        return jnp.arange(self.capacity) < self.num_nodes[..., None]


def init(state: jax.Array, cov: jax.Array, risk: jax.Array, at_goal: jax.Array, capacity: int) -> Tree:
    """A tree of ``capacity`` slots holding only the root ``state [4]``, ``cov [3, 3]``."""
    n = capacity
    return Tree(
        state=jnp.zeros((n, 4)).at[0].set(state),
        cov=jnp.zeros((n, 3, 3)).at[0].set(cov),
        time=jnp.zeros((n,)),
        risk=jnp.zeros((n,)).at[0].set(risk),
        risk_sum=jnp.zeros((n,)).at[0].set(risk),
        parent=jnp.full((n,), Tree.NO_PARENT, jnp.int32),
        depth=jnp.zeros((n,), jnp.int32),
        at_goal=jnp.zeros((n,), bool).at[0].set(at_goal),
        num_nodes=jnp.asarray(1, jnp.int32),
        overflow=jnp.asarray(False),
    )


@struct.dataclass
class Branch:
    """``M`` extensions of ``S`` steps each, as produced by ``steer.extend``; branch ``m``
    is its first ``length[m]`` steps."""

    state: jax.Array  # [M, S, 4]
    cov: jax.Array  # [M, S, 3, 3]
    time: jax.Array  # [M, S] s since the root
    risk: jax.Array  # [M, S]
    risk_sum: jax.Array  # [M, S] risk summed over the path from the root
    depth: jax.Array  # [M, S] int32
    at_goal: jax.Array  # [M, S] bool
    length: jax.Array  # [M] int32 feasible prefix


@struct.dataclass
class StartNodes:
    """The ``M`` nodes that ``steer.extend`` grows its lanes from (Alg. 1: the nearest
    nodes of a sample): the tree fields the extension reads."""

    state: jax.Array  # [M, 4]
    cov: jax.Array  # [M, 3, 3]
    time: jax.Array  # [M] s since the root
    risk_sum: jax.Array  # [M] risk summed over the path from the root
    depth: jax.Array  # [M] int32


def start_nodes(tree: Tree, slots: jax.Array) -> StartNodes:
    """The nodes of the tree at ``slots [M]``."""
    return StartNodes(state=tree.state[slots], cov=tree.cov[slots], time=tree.time[slots],
                      risk_sum=tree.risk_sum[slots], depth=tree.depth[slots])


def end_slots(tree: Tree, branch: Branch) -> jax.Array:
    """``[M]``: the slot that ``insert`` will give the last step of each branch (valid
    where ``length > 0`` and below the capacity)."""
    return tree.num_nodes + jnp.cumsum(branch.length) - 1


@functools.partial(jax.jit, inline=True)
def insert(tree: Tree, parents: jax.Array, branch: Branch) -> tuple[Tree, jax.Array]:
    """Appends the feasible prefix of each branch, branch ``m`` hanging from node
    ``parents[m]`` (``[M]`` int; it may be a slot filled by an earlier branch of the same
    call, see ``end_slots``). Returns the tree and the slot ``[M, S]`` of every step
    (``capacity`` where the step was not stored)."""
    m, s = branch.risk.shape
    n = tree.capacity
    step = jnp.arange(s)
    kept = step[None, :] < branch.length[:, None]  # [M, S]
    first = tree.num_nodes + jnp.cumsum(branch.length) - branch.length  # [M] slot of each first step
    slot = jnp.where(kept, first[:, None] + step[None, :], n)
    slot = jnp.where(slot < n, slot, n)  # past the budget: dropped
    parent = jnp.where(step[None, :] == 0, parents[:, None], slot - 1).astype(jnp.int32)

    def put(field, values):
        flat = values.reshape((m * s,) + values.shape[2:])
        return field.at[slot.reshape(-1)].set(flat, mode="drop")

    total = jnp.sum(branch.length)
    tree = tree.replace(
        state=put(tree.state, branch.state),
        cov=put(tree.cov, branch.cov),
        time=put(tree.time, branch.time),
        risk=put(tree.risk, branch.risk),
        risk_sum=put(tree.risk_sum, branch.risk_sum),
        parent=put(tree.parent, parent),
        depth=put(tree.depth, branch.depth),
        at_goal=put(tree.at_goal, branch.at_goal),
        num_nodes=jnp.minimum(tree.num_nodes + total, n).astype(jnp.int32),
        overflow=tree.overflow | (tree.num_nodes + total > n),
    )
    return tree, slot


def path_slots(tree: Tree, leaf: jax.Array, max_len: int) -> tuple[jax.Array, jax.Array]:
    """Slots ``[max_len]`` of the root-to-``leaf`` path (root first) and their ``valid``
    mask; the tree's depth limit guarantees ``depth[leaf] < max_len``."""
    depth = tree.depth[leaf]

    def walk(i, carry):
        node, slots = carry
        return jnp.maximum(tree.parent[node], 0), slots.at[depth - i].set(node)

    _, slots = jax.lax.fori_loop(0, depth + 1, walk, (leaf, jnp.zeros(max_len, jnp.int32)))
    valid = jnp.arange(max_len) <= depth
    return jnp.where(valid, slots, 0), valid
