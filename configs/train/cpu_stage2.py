"""Stage 2 of the shipped ``checkpoints/cpu`` (the closed loop's detector), trained on its
trained stage 1 (issue 12): the head that refines (``configs/detector/cpu.py``: LayerNorm,
leaky ReLUs, the refinement branch on the RoI feature too) with dropout at rate 0.5 on the
RoI feature where the refinement branch reads it (``RCNNConfig.refine_feature_dropout``:
an epistemic part of the box variance) and the sizes coded against the mean car size
(``RCNNConfig.size_anchor``, the stage-1 anchor), stage 1 taken from ``checkpoints/cpu``
and frozen, the data of ``configs/train/cpu.py``; 4.5 + 2.25 epochs of the two stage-2
phases (1800 + 900 steps of four frames), 42 minutes on the 2-core CPU. The stage 2 shipped
before it (neither setting, 2 + 1 epochs) and a run at rate 0.4 are in the model card."""

import dataclasses
import pathlib

from jaxav.config import load_config

ROOT = pathlib.Path(__file__).resolve().parents[2]


def get_config():
    full = load_config(ROOT / "configs" / "train" / "cpu.py")
    rcnn = dataclasses.replace(full.model.rcnn, refine_feature_dropout=0.5, size_anchor=full.model.rpn.mean_size)
    return dataclasses.replace(full, model=dataclasses.replace(full.model, rcnn=rcnn),
                               stage1_from=str(ROOT / "checkpoints" / "cpu"), rpn_epochs=0.0, rcnn_epochs=4.5,
                               aleatoric_epochs=2.25)
