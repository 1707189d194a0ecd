"""Stage 2 of ``checkpoints/cpu_kitti`` retrained on its trained stage 1 with dropout on
the RoI feature where the refinement branch reads it (``RCNNConfig.refine_feature_dropout``
at rate 0.4, issue 12 item 4: an epistemic part of the box variance that is not ~1%): the
data of ``configs/train/cpu_kitti.py``, stage 1 taken from ``checkpoints/cpu_kitti`` and
frozen, the shipped model's stage-2 schedule (3 + 1.5 epochs, 1200 + 600 steps of four
frames), 37 minutes on the 2-core CPU. Scored by ``python -m eval detector --model
DIR/model --frames 200 --no-surrogate`` against ``checkpoints/cpu_kitti``: the epistemic
share of the centre variance 0.3% -> 9.0% on the simulated val frames and 0.5% -> 9.1% on
the three real ones (goal 10%), the refinement gain 0.051 -> 0.042 (goal 0.05), 3D AP@0.7
79.2 -> 76.3; not shipped (README, "The KITTI-protocol detector", with the shorter runs
at rate 0.2 and their control)."""

import dataclasses
import pathlib

from jaxav.config import load_config

ROOT = pathlib.Path(__file__).resolve().parents[2]


def get_config():
    full = load_config(ROOT / "configs" / "train" / "cpu_kitti.py")
    rcnn = dataclasses.replace(full.model.rcnn, refine_feature_dropout=0.4)
    return dataclasses.replace(full, model=dataclasses.replace(full.model, rcnn=rcnn),
                               stage1_from=str(ROOT / "checkpoints" / "cpu_kitti"), rpn_epochs=0.0, rcnn_epochs=3.0,
                               aleatoric_epochs=1.5)
