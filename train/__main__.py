"""``python -m train --config FILE --workdir DIR [--set name=value ...]``

Trains the detector of ``FILE`` (``configs/train/*.py`` returns a ``TrainConfig``;
``configs/detector/*.py`` a ``DetectorConfig``, trained with the ``TrainConfig``
defaults) in ``DIR``, resuming from its newest checkpoint; ``--set`` overrides any
field, e.g. ``--set batch_size=2 data.sim.lidar.channels=16``. Compiled programs can be
cached across runs with JAX's own ``JAX_COMPILATION_CACHE_DIR``.
"""

from __future__ import annotations

import argparse
import sys

from jaxav import checkpoint, files
from jaxav.config import ConfigError
from jaxav.data.kitti import KittiFormatError
from train import config as config_lib
from train.log import to_json
from train.trainer import TrainingError, train_and_evaluate

SUMMARY = ("ap/bev@0.7/moderate", "ap/3d@0.7/moderate", "coverage_2sigma/mean")  # printed at the end


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="configs/train/*.py or configs/detector/*.py")
    parser.add_argument("--workdir", required=True, help="run directory: checkpoints, logs, evaluation, model")
    parser.add_argument("--set", action="extend", nargs="+", default=[], metavar="NAME=VALUE", help="override fields")
    args = parser.parse_args(argv)
    try:
        cfg = config_lib.load(args.config, args.set)
    except ConfigError as e:
        parser.error(str(e))
    try:
        results = train_and_evaluate(cfg, args.workdir)
    except (TrainingError, KittiFormatError, checkpoint.CheckpointError, files.OutputError) as e:
        parser.exit(1, f"python -m train: error: {e}\n")
    print(to_json({k: results[k] for k in SUMMARY if k in results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
