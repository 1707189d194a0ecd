"""The published PointRCNN sizes (OpenPCDet ``pointrcnn.yaml``) with the paper's
MC-dropout layers (512, 1024, D = 256) and T = 6 passes, and the stage-2 head of the
shipped ``checkpoints/cpu_kitti`` (issue 12): LayerNorm, leaky ReLUs, the refinement
branch on the RoI feature too with dropout 0.5 of its own there, sizes coded against the
mean car size (as PointRCNN's stage 2), dropout 0.2 in the stack (at the paper's 0.5 the
refinement barely learns); meant for a GPU, never trained here."""

import dataclasses

from jaxav.perception.model import DetectorConfig
from jaxav.perception.rcnn import RCNNConfig
from jaxav.perception.rpn import RPNConfig


def get_config() -> DetectorConfig:
    rcnn = dataclasses.replace(
        RCNNConfig(), head_norm=True, head_negative_slope=0.1, refine_from_roi_feature=True, dropout_rate=0.2,
        refine_feature_dropout=0.5, size_anchor=RPNConfig().mean_size,
    )
    return DetectorConfig(rcnn=rcnn)
