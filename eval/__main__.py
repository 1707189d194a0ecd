"""``python -m eval``: the main job on the embedded default world.

Until the closed-loop evaluation lands, the main job samples one scenario of the
default simulated highway, casts a KITTI-like LiDAR scan of it and renders both:
``out/scene.png`` (world frame, bird's-eye view) and a JSON summary on stdout.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import jax
import numpy as np

from jaxav.config import ConfigError, apply_overrides, load_config
from jaxav.sim import lidar
from jaxav.sim.scenario import sample


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["detector"]:  # python -m eval detector ...: the detection evaluation
        from eval import detector

        return detector.main(argv[1:])
    parser = argparse.ArgumentParser(prog="python -m eval", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/sim/default.py", help="scenario configuration file")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a config field")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out", help="folder for the figure")
    args = parser.parse_args(argv)

    import matplotlib.pyplot as plt

    from jaxav import viz

    try:
        cfg = apply_overrides(load_config(args.config), args.set)
    except ConfigError as e:
        parser.error(str(e))
    lidar_cfg = lidar.LidarConfig.hdl64()
    key_scene, key_scan = jax.random.split(jax.random.key(args.seed))
    scenario = jax.jit(sample, static_argnums=1)(key_scene, cfg)
    scan = jax.jit(lidar.scan, static_argnums=2)(key_scan, scenario, lidar_cfg)

    fig, ax = plt.subplots(figsize=(14, 4.5))
    viz.plot_scenario(ax, scenario)
    viz.plot_points_world(ax, scan.points, scan.valid, scan.instance, scenario.ego_state, lidar_cfg.mount_height)
    ax.legend(loc="upper right", fontsize=7, ncol=5)
    ax.set_title(f"Simulated highway, seed {args.seed}: {int(scan.valid.sum())} LiDAR returns")
    path = viz.save_figure(fig, pathlib.Path(args.out) / "scene.png")

    labels = scan.labels
    seen = np.asarray(labels.valid & (labels.num_points > 0))
    summary = {
        "figure": str(path),
        "vehicles": int(scenario.vehicles.valid.sum()),
        "vehicles_with_points": int(seen.sum()),
        "returns": int(scan.valid.sum()),
        "rays": int(scan.valid.shape[0]),
        "goal_distance_m": round(float(scenario.goal[0] - scenario.ego_state[0]), 2),
        "median_points_per_seen_vehicle": float(np.median(np.asarray(labels.num_points)[seen])) if seen.any() else 0.0,
    }
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
