"""Detector latency per frame: T = 1 and T = 6 MC-dropout passes on the cpu config, and the paper config.

One frame is a synthetic cloud of the configuration's size (ground plus a few car-like
clusters) through the untrained model; the timing covers the whole jitted ``predict``
call (stage 1, RoI pooling and encoding, T stage-2 head passes, the uncertainty
reductions and the final NMS). ``t6_over_t1`` is the cost of the extra passes, which
re-run only the stage-2 head.

``kernels`` times stage 1's kernels on the synthetic frame at the first set abstraction's
sizes against the implementations they replaced, timed in alternation, each pair with
the same outputs: ``nth_true`` under every ball query and RoI pool (the first valid
points of each row of a mask, in index order) against ``running_count_nth_true`` (a
running count over the whole row as two triangular matmuls, then a binary search per
rank); ``farthest_point_sample`` against ``argmax_farthest_point_sample``; ``three_nn``
(the feature propagation onto every point) against ``argmin_rounds_three_nn``.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxav.config import load_config
from jaxav.perception import pointnet2
from jaxav.perception.model import DetectorConfig, init_model, predict

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "configs" / "detector"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--configs", nargs="+", default=["cpu", "paper"], help="names in configs/detector/")
    parser.add_argument("--samples", nargs="+", type=int, default=[1, 6], help="T values to time")
    parser.add_argument("--repeats", type=int, default=10, help="timed calls per T (the paper config: a fifth)")
    parser.add_argument("--seed", type=int, default=0)


def synthetic_frame(cfg: DetectorConfig, seed: int) -> tuple[jax.Array, jax.Array]:
    """``points [1, N, 4]`` and ``valid [1, N]``: 80 % ground within 40 m, 20 % in eight
    car-sized clusters."""
    rng = np.random.default_rng(seed)
    n = cfg.num_points
    n_car = n // 5
    centres = np.concatenate([rng.uniform([-30, -15], [30, 15], (8, 2)), np.full((8, 1), -0.9)], -1)
    cars = centres[rng.integers(0, 8, n_car)] + rng.uniform([-2, -0.8, -0.75], [2, 0.8, 0.75], (n_car, 3))
    ground = np.concatenate([rng.uniform([-40, -40], [40, 40], (n - n_car, 2)), np.full((n - n_car, 1), -1.73)], -1)
    xyz = np.concatenate([cars, ground])
    points = np.concatenate([xyz, rng.uniform(0, 1, (n, 1))], -1).astype(np.float32)
    return jnp.asarray(points[rng.permutation(n)][None]), jnp.ones((1, n), bool)


def running_count_nth_true(mask: jax.Array, ranks: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The baseline of ``pointnet2.nth_true`` (its implementation before): the inclusive
    running count ``[S, N]`` as triangular matmuls over blocks of 64, then
    ``searchsorted`` per rank."""
    s, n = mask.shape
    blocks = jnp.pad(mask.astype(jnp.float32), ((0, 0), (0, -n % 64))).reshape(s, -1, 64)
    exact = jax.lax.Precision.HIGHEST
    inner = jnp.matmul(blocks, jnp.triu(jnp.ones((64, 64), jnp.float32)), precision=exact)
    nb = blocks.shape[1]
    before = jnp.matmul(inner[..., -1], jnp.triu(jnp.ones((nb, nb), jnp.float32), 1), precision=exact)
    running = (inner + before[..., None]).reshape(s, -1)[:, :n].astype(jnp.int32)
    index = jax.vmap(lambda r, q: jnp.searchsorted(r, q + 1, side="left"))(running, ranks)
    return index.astype(jnp.int32), running[:, -1]


def argmax_farthest_point_sample(points: jax.Array, num_samples: int) -> jax.Array:
    """The baseline of ``pointnet2.farthest_point_sample`` on a full cloud (its
    implementation before): the distance update on ``[3, N]`` coordinates and ``argmax``."""
    coords = points.T

    def body(i, state):
        min_dist, indices = state
        min_dist = jnp.minimum(min_dist, jnp.sum((coords - points[indices[i - 1]][:, None]) ** 2, 0))
        return min_dist, indices.at[i].set(jnp.argmax(min_dist).astype(jnp.int32))

    init = (jnp.full(points.shape[0], jnp.inf), jnp.zeros(num_samples, jnp.int32))
    return jax.lax.fori_loop(1, num_samples, body, init)[1]


def argmin_rounds_three_nn(points: jax.Array, known: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The baseline of ``pointnet2.three_nn`` with every known point valid (its
    implementation before): three rounds of argmin over all ``[N, M]`` distances."""
    d2 = pointnet2.squared_distances(points, known)
    columns = jnp.arange(known.shape[0])
    dist, indices = [], []
    for _ in range(3):
        j = jnp.argmin(d2, -1)
        dist.append(jnp.take_along_axis(d2, j[:, None], 1)[:, 0])
        indices.append(j)
        d2 = jnp.where(columns[None, :] == j[:, None], jnp.inf, d2)
    return jnp.sqrt(jnp.stack(dist, -1)), jnp.stack(indices, -1).astype(jnp.int32)


def _time_pair(kernels: dict[str, Any], args: tuple, repeats: int) -> dict[str, Any]:
    """Median ms of two jitted kernels (the first the shipped one, the second its
    baseline) on the same ``args``, timed in alternation, and whether their outputs
    are equal."""
    results = {name: jax.block_until_ready(f(*args)) for name, f in kernels.items()}
    same = all(bool(jnp.array_equal(a, b)) for a, b in zip(*map(jax.tree.leaves, results.values())))
    times: dict[str, list[float]] = {name: [] for name in kernels}
    for _ in range(repeats):
        for name, f in kernels.items():
            start = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[name].append(1e3 * (time.perf_counter() - start))
    out: dict[str, Any] = {"same_output": same}
    out.update({f"{name}_median_ms": statistics.median(t) for name, t in times.items()})
    fast, baseline = kernels
    out["speedup"] = out[f"{baseline}_median_ms"] / out[f"{fast}_median_ms"]
    return out


def bench_kernels(cfg: DetectorConfig, points: jax.Array, repeats: int) -> dict[str, Any]:
    """The stage-1 kernels against the implementations they replaced (module docstring),
    on the synthetic frame at the first set abstraction's sizes."""
    xyz = points[0, :, :3]
    samples = cfg.backbone.num_points[0]
    fps = jax.jit(lambda p: pointnet2.farthest_point_sample(p, samples)[0])
    centres = xyz[fps(xyz)]
    radius, k = cfg.backbone.radii[0][-1], cfg.backbone.num_neighbors[0][-1]
    mask = pointnet2.squared_distances(centres, xyz) < radius**2
    ranks = jnp.broadcast_to(jnp.arange(k), (mask.shape[0], k))
    nth = _time_pair({"packed_words": jax.jit(pointnet2.nth_true), "running_count": jax.jit(running_count_nth_true)},
                     (mask, ranks), repeats)
    sampling = _time_pair(
        {"max_then_index": fps, "argmax": jax.jit(lambda p: argmax_farthest_point_sample(p, samples))}, (xyz,), repeats
    )
    two_level = jax.jit(lambda p, q: pointnet2.three_nn(p, q)[:2])
    nearest = _time_pair({"two_level": two_level, "argmin_rounds": jax.jit(argmin_rounds_three_nn)}, (xyz, centres),
                         repeats)
    return {
        "nth_true": {"mask": list(mask.shape), "neighbors": k, **nth},
        "farthest_point_sample": {"points": xyz.shape[0], "samples": samples, **sampling},
        "three_nn": {"points": xyz.shape[0], "known": samples, **nearest},
    }


def bench_config(name: str, samples: list[int], repeats: int, seed: int) -> dict[str, Any]:
    """Times ``predict`` for each T; the T values are timed in alternation (one call of
    each per round) so that a busy machine slows them alike."""
    cfg = load_config(CONFIGS / f"{name}.py")
    model = init_model(cfg, jax.random.key(seed))
    points, valid = synthetic_frame(cfg, seed)
    key = jax.random.key(seed)
    out: dict[str, Any] = {"num_points": cfg.num_points, "rois": cfg.rpn.nms_post_test}
    times: dict[int, list[float]] = {t: [] for t in samples}

    def call(t: int) -> float:
        start = time.perf_counter()
        jax.block_until_ready(predict(model, points, valid, key, num_samples=t))
        return time.perf_counter() - start

    for t in samples:
        out[f"T={t}"] = {"first_call_s": call(t)}  # compiles
        call(t)
    for _ in range(repeats):
        for t in samples:
            times[t].append(1e3 * call(t))
    for t in samples:
        out[f"T={t}"].update(median_ms=statistics.median(times[t]), min_ms=min(times[t]), repeats=repeats)
    if len(samples) >= 2:
        lo, hi = out[f"T={min(samples)}"], out[f"T={max(samples)}"]
        out[f"t{max(samples)}_over_t{min(samples)}"] = hi["median_ms"] / lo["median_ms"]
        out[f"t{max(samples)}_over_t{min(samples)}_min"] = hi["min_ms"] / lo["min_ms"]
    out["kernels"] = bench_kernels(cfg, points, repeats)
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    results = {}
    for name in args.configs:
        repeats = max(1, args.repeats // 5) if name == "paper" else args.repeats
        results[name] = bench_config(name, args.samples, repeats, args.seed)
    return {"configs": results}
