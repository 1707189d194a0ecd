"""``python -m jaxav.data --out DIR --num-frames N --seed S [--config configs/sim/default.py]
[--set scenario.num_lanes=3 --set lidar.NAME=VALUE]``: simulated frames in the KITTI layout
(``jaxav.data.generate``), resumed where a stopped run left off, with a progress bar."""

from __future__ import annotations

import argparse
import sys
import time

from jaxav.data import generate


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jaxav.data", description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="dataset directory (created; resumed if it exists)")
    parser.add_argument("--num-frames", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default=str(generate.DEFAULT_CONFIG), help="scenario config file")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override, e.g. scenario.num_lanes=3 or lidar.NAME=VALUE (repeatable)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.num_frames < 1:
        parser.error(f"--num-frames {args.num_frames}: must be at least 1")
    try:
        config = generate.default_config(args.config, tuple(args.set))
        start = time.perf_counter()
        written = generate.generate(args.out, args.num_frames, args.seed, config)
    except ValueError as error:  # KittiFormatError, ConfigError, OutputError and a manifest mismatch
        sys.exit(f"python -m jaxav.data: error: {error}")
    seconds = time.perf_counter() - start
    print(f"wrote {written} frame(s) to {args.out} in {seconds:.1f} s ({written / max(seconds, 1e-9):.2f} frames/s)")


if __name__ == "__main__":
    main()
