"""Stage 2 of ``checkpoints/cpu_kitti`` retrained on its trained stage 1 with dropout on
the RoI feature where the refinement branch reads it (``RCNNConfig.refine_feature_dropout``,
issue 12 item 4: an epistemic part of the box variance that is not ~1%): the data of
``configs/train/cpu_kitti.py``, stage 1 taken from ``checkpoints/cpu_kitti`` and frozen,
2 + 1 epochs of the two stage-2 phases (800 + 400 steps of four frames)."""

import dataclasses
import pathlib

from jaxav.config import load_config

ROOT = pathlib.Path(__file__).resolve().parents[2]


def get_config():
    full = load_config(ROOT / "configs" / "train" / "cpu_kitti.py")
    rcnn = dataclasses.replace(full.model.rcnn, refine_feature_dropout=True)
    return dataclasses.replace(full, model=dataclasses.replace(full.model, rcnn=rcnn),
                               stage1_from=str(ROOT / "checkpoints" / "cpu_kitti"), rpn_epochs=0.0, rcnn_epochs=2.0,
                               aleatoric_epochs=1.0)
