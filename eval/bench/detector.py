"""Detector latency per frame: T = 1 and T = 6 MC-dropout passes on the cpu config, and the paper config.

One frame is a synthetic cloud of the configuration's size (ground plus a few car-like
clusters) through the untrained model; the timing covers the whole jitted ``predict``
call (stage 1, RoI pooling and encoding, T stage-2 head passes, the uncertainty
reductions and the final NMS). ``t6_over_t1`` is the cost of the extra passes, which
re-run only the stage-2 head.

``nth_true`` times the kernel under every ball query and RoI pool (the first valid
points of each row of a mask, in index order) on the ball query of the first set
abstraction (its centres, its larger radius, the synthetic frame) against the kernel it
replaced (``running_count_nth_true``, a running count over the whole row as two
triangular matmuls, then a binary search per rank); both give the same indices.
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


def bench_nth_true(cfg: DetectorConfig, points: jax.Array, repeats: int) -> dict[str, Any]:
    """``pointnet2.nth_true`` against ``running_count_nth_true`` on the first set
    abstraction's ball query (module docstring), timed in alternation."""
    xyz = points[0, :, :3]
    centres = xyz[jax.jit(pointnet2.farthest_point_sample, static_argnums=1)(xyz, cfg.backbone.num_points[0])[0]]
    radius, k = cfg.backbone.radii[0][-1], cfg.backbone.num_neighbors[0][-1]
    mask = pointnet2.squared_distances(centres, xyz) < radius**2
    ranks = jnp.broadcast_to(jnp.arange(k), (mask.shape[0], k))
    kernels = {"packed_words": jax.jit(pointnet2.nth_true), "running_count": jax.jit(running_count_nth_true)}
    results = {name: jax.block_until_ready(f(mask, ranks)) for name, f in kernels.items()}
    same = all(bool(jnp.array_equal(a, b)) for a, b in zip(*results.values()))
    times: dict[str, list[float]] = {name: [] for name in kernels}
    for _ in range(repeats):
        for name, f in kernels.items():
            start = time.perf_counter()
            jax.block_until_ready(f(mask, ranks))
            times[name].append(1e3 * (time.perf_counter() - start))
    out: dict[str, Any] = {"mask": list(mask.shape), "neighbors": k, "same_indices": same}
    out.update({f"{name}_median_ms": statistics.median(t) for name, t in times.items()})
    out["speedup"] = out["running_count_median_ms"] / out["packed_words_median_ms"]
    return out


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
    out["nth_true"] = bench_nth_true(cfg, points, repeats)
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    results = {}
    for name in args.configs:
        repeats = max(1, args.repeats // 5) if name == "paper" else args.repeats
        results[name] = bench_config(name, args.samples, repeats, args.seed)
    return {"configs": results}
