"""PointNet++ building blocks (Qi et al. 2017) with fixed shapes, as PointRCNN uses them.

The kernels (sampling, ball query, grouping, interpolation) are written for one point
cloud and follow the reference CUDA kernels of PointNet++ / OpenPCDet; a ``valid`` mask
stands in for ragged clouds. The Flax NNX modules take a leading batch axis ``B`` and
vmap the kernels over it. Distances are Euclidean, in metres.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import jax
import jax.numpy as jnp
from flax import nnx


def _all_valid(points: jax.Array, valid: jax.Array | None) -> jax.Array:
    return jnp.ones(points.shape[0], bool) if valid is None else valid


def squared_distances(a: jax.Array, b: jax.Array) -> jax.Array:
    """Pairwise squared distances ``[S, N]`` of ``a [S, 3]`` and ``b [N, 3]``, one
    coordinate at a time (exact differences, and a layout that vectorises on CPU)."""
    return sum((a[:, i, None] - b[None, :, i]) ** 2 for i in range(a.shape[-1]))


_WORD = 32  # mask bits per packed word


@functools.partial(jax.jit, inline=True)
def nth_true(mask: jax.Array, ranks: jax.Array) -> tuple[jax.Array, jax.Array]:
    """For each row of ``mask [S, N]``, the index of its ``ranks [S, k]``-th true entry
    (0-based, in index order) and the number of true entries ``[S]``; indices of ranks
    beyond that number are ``N``.

    Exact integer work without an ``[S, N]`` running count: the mask packed into 32-bit
    words (``population_count`` gives each word's count, a running sum over the words
    their ends), a binary search over the word ends for the word that holds each rank,
    then a five-step binary search on that word's bits for the bit itself (on the CPU
    several times faster than the running count over the whole row, searched per rank,
    that it replaced: ``docs/architecture.md``, "The detector")."""
    s, n = mask.shape
    bits = jnp.pad(mask, ((0, 0), (0, -n % _WORD))).reshape(s, -1, _WORD).astype(jnp.uint32)
    words = jnp.sum(bits << jnp.arange(_WORD, dtype=jnp.uint32), -1, dtype=jnp.uint32)  # [S, W] bit j: entry j
    counts = jax.lax.population_count(words).astype(jnp.int32)  # [S, W]
    ends = jnp.cumsum(counts, -1)  # [S, W] true entries up to each word's end
    word = jax.vmap(lambda e, q: jnp.searchsorted(e, q + 1, side="left", method="scan"))(ends, ranks)  # [S, k]
    held = jnp.minimum(word, words.shape[1] - 1)  # word == W: the rank is beyond the last true entry
    rows = jnp.arange(s)[:, None]
    bits_of = words[rows, held]  # [S, k]
    in_word = ranks - (ends[rows, held] - counts[rows, held])  # the rank among the word's true entries
    position = jnp.zeros_like(ranks)  # the largest p with at most in_word true bits below bit p
    for step in (16, 8, 4, 2, 1):
        trial = position + step
        below = jax.lax.population_count(bits_of & ((jnp.uint32(1) << trial.astype(jnp.uint32)) - 1))
        position = jnp.where(below.astype(jnp.int32) <= in_word, trial, position)
    index = jnp.where(word < words.shape[1], held * _WORD + position, n)
    return index.astype(jnp.int32), ends[:, -1]


def farthest_point_sample(
    points: jax.Array, num_samples: int, valid: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """Farthest point sampling of ``num_samples`` indices ``[S]`` into ``points [N, 3]``.

    Starts at the first valid point (index 0 for a full cloud, as the PointNet++ kernel
    does) and repeatedly takes the valid point farthest (squared distance) from all
    points taken so far; ties go to the lowest index. Returns ``(indices [S] int32,
    sample_valid [S])``: when there are fewer valid points than samples, the surplus
    samples repeat already-taken points and are marked invalid.

    The farthest point is found as the maximum, then the lowest index holding it: two
    plain reductions, which XLA vectorises on the CPU, where ``argmax`` (a reduction of
    value-index pairs) is not (9-16x slower at 4096 and 16384 points)."""
    n = points.shape[0]
    valid = _all_valid(points, valid)
    start = jnp.argmax(valid).astype(jnp.int32)
    min_dist = jnp.where(valid, jnp.inf, -1.0)  # [N] squared distance to the taken set
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    index = jnp.arange(n, dtype=jnp.int32)

    def body(i, state):
        min_dist, indices = state
        last = points[indices[i - 1]]
        d = (x - last[0]) ** 2 + (y - last[1]) ** 2 + (z - last[2]) ** 2
        min_dist = jnp.where(valid, jnp.minimum(min_dist, d), -1.0)
        farthest = jnp.min(jnp.where(min_dist == jnp.max(min_dist), index, n))
        return min_dist, indices.at[i].set(farthest)

    indices = jnp.zeros(num_samples, jnp.int32).at[0].set(start)
    _, indices = jax.lax.fori_loop(1, num_samples, body, (min_dist, indices))
    return indices, jnp.arange(num_samples) < jnp.sum(valid)


@functools.partial(jax.jit, static_argnames=("radius", "num_neighbors"), inline=True)
def ball_query(
    points: jax.Array, centers: jax.Array, radius: float, num_neighbors: int, valid: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """The first ``num_neighbors`` (k) valid points of ``points [N, 3]`` in index order
    that lie strictly within ``radius`` of each of ``centers [S, 3]``, as the PointNet++
    kernel does. Returns ``(indices [S, k] int32, count [S] int32)``: a ball with fewer
    than k hits repeats its first hit in the remaining slots; an empty ball (count 0)
    holds index 0 everywhere and must be masked by the caller (``group`` zeroes it)."""
    valid = _all_valid(points, valid)
    within = (squared_distances(centers, points) < radius**2) & valid[None, :]  # [S, N]
    slots = jnp.broadcast_to(jnp.arange(num_neighbors), (centers.shape[0], num_neighbors))
    indices, hits = nth_true(within, slots)  # [S, k], [S]
    count = jnp.minimum(hits, num_neighbors)
    first = jnp.where(count > 0, indices[:, 0], 0)  # [S]
    indices = jnp.where(slots < count[:, None], indices, first[:, None])
    return indices, count


def group(
    points: jax.Array, features: jax.Array | None, centers: jax.Array, indices: jax.Array, count: jax.Array
) -> jax.Array:
    """Grouped inputs ``[S, k, 3 + C]`` of a ball query: the neighbours' coordinates
    relative to their centre, then their ``features [N, C]`` (none when ``None``);
    empty balls (``count == 0``) are all zeros, as in OpenPCDet's ``QueryAndGroup``."""
    grouped = points[indices] - centers[:, None, :]  # [S, k, 3]
    if features is not None:
        grouped = jnp.concatenate([grouped, features[indices]], -1)
    return jnp.where((count > 0)[:, None, None], grouped, 0.0)


@functools.partial(jax.jit, inline=True)
def three_nn(
    points: jax.Array, known: jax.Array, known_valid: jax.Array | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The three nearest valid points of ``known [M, 3]`` to each of ``points [N, 3]``.
    Returns ``(distance [N, 3], indices [N, 3] int32, found [N, 3])``, nearest first,
    ties to the lower index; ``found`` is false (index 0, distance 0) for slots beyond
    the number of valid known points.

    Two levels, exact: the known points in ``G`` consecutive groups, the nearest distance
    to each group ``[N, G]`` (one reduction over the ``[N, M]`` distances, which XLA
    fuses without storing them), the three groups nearest by it, then the three nearest
    among those groups' points only. A point of the three nearest lies in one of the
    three nearest groups (ordered by nearest distance, then index): otherwise three other
    groups each held a nearer point. Three rounds of argmin over all ``[N, M]``
    distances, which this replaced, are 6-8x slower at 4096 x 1024."""
    m = known.shape[0]
    known_valid = _all_valid(known, known_valid)
    size = _nn_group_size(m)
    if size == m:  # too few points for three groups: one group is all of them
        return _nearest_three(squared_distances(points, known), known_valid, jnp.arange(m))
    pad = -m % size
    known = jnp.pad(known, ((0, pad), (0, 0)))
    known_valid = jnp.pad(known_valid, (0, pad))
    # An invalid point is as far as a float goes (a group of them is still a distinct
    # choice); a group already taken is farther (inf).
    far = jnp.finfo(known.dtype).max
    d2 = jnp.where(known_valid[None, :], squared_distances(points, known), far)
    to_group = jnp.min(d2.reshape(points.shape[0], -1, size), -1)  # [N, G]
    groups = jnp.arange(to_group.shape[1])
    taken = []
    for _ in range(3):
        g = jnp.argmin(to_group, -1)
        taken.append(g)
        to_group = jnp.where(groups[None, :] == g[:, None], jnp.inf, to_group)
    taken = jnp.sort(jnp.stack(taken, -1), -1)  # [N, 3] in index order: ties keep the lower index
    candidates = (taken[:, :, None] * size + jnp.arange(size)).reshape(points.shape[0], -1)  # [N, 3 size]
    near = known[candidates]  # [N, 3 size, 3]
    d2 = sum((points[:, None, i] - near[..., i]) ** 2 for i in range(3))
    return _nearest_three(d2, known_valid[candidates], candidates)


def _nn_group_size(m: int) -> int:
    """Points per group of ``three_nn``: the power of two nearest ``sqrt(m) / 2`` (16 of
    1024, 32 of 4096: the fastest measured), ``m`` itself when that leaves fewer than
    four groups."""
    size = 2 ** max(2, round(math.log2(max(math.sqrt(m) / 2, 1.0))))
    return size if m >= 4 * size else m


def _nearest_three(
    d2: jax.Array, valid: jax.Array, columns: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Three rounds of argmin over squared distances ``d2 [N, K]`` of candidates
    ``columns [K]`` or ``[N, K]`` (ascending; ``valid`` alike): ``three_nn``'s outputs."""
    d2 = jnp.where(valid, d2, jnp.inf)
    position = jnp.arange(d2.shape[1])
    columns = jnp.broadcast_to(columns, d2.shape)
    dist, indices = [], []
    for _ in range(3):  # three rounds of argmin: cheaper than top_k on CPU
        j = jnp.argmin(d2, -1)[:, None]
        dist.append(jnp.take_along_axis(d2, j, 1)[:, 0])
        indices.append(jnp.take_along_axis(columns, j, 1)[:, 0])
        d2 = jnp.where(position[None, :] == j, jnp.inf, d2)
    dist, indices = jnp.stack(dist, -1), jnp.stack(indices, -1).astype(jnp.int32)
    found = jnp.isfinite(dist)
    return jnp.sqrt(jnp.where(found, dist, 0.0)), jnp.where(found, indices, 0), found


@functools.partial(jax.jit, inline=True)
def interpolate(
    points: jax.Array, known: jax.Array, known_features: jax.Array, known_valid: jax.Array | None = None
) -> jax.Array:
    """3-NN inverse-distance-weighted interpolation (PointNet++ feature propagation):
    features ``[N, C]`` at ``points [N, 3]`` from ``known_features [M, C]`` at ``known
    [M, 3]``, with weights ``1 / (d + 1e-8)`` normalised over the three neighbours."""
    dist, indices, found = three_nn(points, known, known_valid)
    weight = jnp.where(found, 1.0 / (dist + 1e-8), 0.0)  # [N, 3]
    weight = weight / jnp.maximum(jnp.sum(weight, -1, keepdims=True), 1e-12)
    return jnp.einsum("nj,njc->nc", weight, known_features[indices])


class SharedMLP(nnx.Module):
    """A point-wise MLP (the 1x1 convolutions of PointNet++): Linear, LayerNorm, ReLU per
    layer over the last axis (Linear, ReLU with ``norm=False``; a leaky ReLU of slope
    ``negative_slope`` below zero when it is not 0). LayerNorm, not batch norm: no batch
    statistics, so training and inference run the same function."""

    def __init__(self, channels: Sequence[int], *, norm: bool = True, negative_slope: float = 0.0, rngs: nnx.Rngs):
        self.linears = nnx.List([nnx.Linear(a, b, rngs=rngs) for a, b in zip(channels[:-1], channels[1:])])
        self.norms = nnx.List([nnx.LayerNorm(b, rngs=rngs) for b in channels[1:]] if norm else [])
        self.negative_slope = negative_slope

    def __call__(self, x: jax.Array) -> jax.Array:
        for i, linear in enumerate(self.linears):
            x = linear(x)
            x = self.norms[i](x) if self.norms else x
            x = jax.nn.relu(x) if self.negative_slope == 0.0 else jax.nn.leaky_relu(x, self.negative_slope)
        return x


class SetAbstractionMSG(nnx.Module):
    """Multi-scale-grouping set abstraction: farthest point sampling of ``num_points``
    centres, then per scale a ball query (radius, k), grouping, a shared MLP and a max
    pool over the k neighbours; the scales' features are concatenated."""

    def __init__(
        self,
        in_channels: int,
        num_points: int,
        radii: Sequence[float],
        num_neighbors: Sequence[int],
        mlps: Sequence[Sequence[int]],
        *,
        rngs: nnx.Rngs,
    ):
        self.num_points = num_points
        self.radii = tuple(radii)
        self.num_neighbors = tuple(num_neighbors)
        self.mlps = nnx.List([SharedMLP((in_channels + 3, *m), rngs=rngs) for m in mlps])
        self.out_channels = sum(m[-1] for m in mlps)

    def __call__(
        self, xyz: jax.Array, features: jax.Array | None, valid: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``xyz [B, N, 3]``, ``features [B, N, C]`` or ``None``, ``valid [B, N]`` ->
        ``(centres [B, S, 3], features [B, S, C_out], valid [B, S])``; invalid centres
        carry zero features."""
        sample, new_valid = jax.vmap(lambda p, v: farthest_point_sample(p, self.num_points, v))(xyz, valid)
        new_xyz = jnp.take_along_axis(xyz, sample[..., None], 1)  # [B, S, 3]
        outputs = []
        for radius, k, mlp in zip(self.radii, self.num_neighbors, self.mlps):

            def grouped_inputs(p, f, c, v):
                indices, count = ball_query(p, c, radius, k, v)
                return group(p, f, c, indices, count)

            grouped = jax.vmap(grouped_inputs)(xyz, features, new_xyz, valid)  # [B, S, k, 3 + C]
            outputs.append(jnp.max(mlp(grouped), axis=2))
        new_features = jnp.where(new_valid[..., None], jnp.concatenate(outputs, -1), 0.0)
        return new_xyz, new_features, new_valid


class FeaturePropagation(nnx.Module):
    """Feature propagation: 3-NN interpolation of the coarse level's features onto the
    finer points, concatenated with the finer points' own features (skip link), then a
    shared MLP; ``channels[0]`` is the concatenated width."""

    def __init__(self, channels: Sequence[int], *, rngs: nnx.Rngs):
        self.mlp = SharedMLP(channels, rngs=rngs)
        self.out_channels = channels[-1]

    def __call__(
        self,
        xyz: jax.Array,
        known_xyz: jax.Array,
        features: jax.Array | None,
        known_features: jax.Array,
        known_valid: jax.Array,
    ) -> jax.Array:
        """``xyz [B, N, 3]``, ``known_xyz [B, M, 3]``, ``features [B, N, C1]`` or
        ``None``, ``known_features [B, M, C2]``, ``known_valid [B, M]`` -> ``[B, N, C_out]``."""
        up = jax.vmap(interpolate)(xyz, known_xyz, known_features, known_valid)  # [B, N, C2]
        if features is not None:
            up = jnp.concatenate([up, features], -1)
        return self.mlp(up)
