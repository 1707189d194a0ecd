"""Stage 2 of ``checkpoints/cpu_kitti`` retrained on its trained stage 1 with dropout on
the RoI feature where the refinement branch reads it (``RCNNConfig.refine_feature_dropout``,
issue 12 item 4: an epistemic part of the box variance that is not ~1%): the data of
``configs/train/cpu_kitti.py``, stage 1 taken from ``checkpoints/cpu_kitti`` and frozen,
2 + 1 epochs of the two stage-2 phases (800 + 400 steps of four frames), 24 minutes on the
2-core CPU. An experiment, not shipped: scored by ``python -m eval detector --model
runs/cpu_kitti_stage2/model --frames 200 --no-surrogate`` against ``checkpoints/cpu_kitti``,
the epistemic share of the centre variance rises from 0.3% to 5.7% on the simulated val
frames and from 0.5% to 7.4% on the three real frames (goal 10%), while the refinement gain
falls from 0.051 to 0.036 (goal 0.05) and the 3D AP@0.7 from 79.2 to 72.6. The control run
of the same schedule without the dropout (``--set model.rcnn.refine_feature_dropout=False``)
falls as far (0.035, 71.6) and keeps the share at 0.3% / 0.45%: the loss is this shorter
stage-2 schedule's (the shipped model's stage 2 had 3 + 1.5 epochs), not the dropout's
(README, "The KITTI-protocol detector")."""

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
