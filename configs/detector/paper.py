"""The published PointRCNN sizes (OpenPCDet ``pointrcnn.yaml``) with the paper's
MC-dropout layers (512, 1024, D = 256) and T = 6 passes, and the stage-2 head that
refines (LayerNorm, leaky ReLUs, the refinement branch on the RoI feature too: issue
12), dropout 0.2 (at the paper's 0.5 the refinement barely learns); meant for a GPU."""

import dataclasses

from jaxav.perception.model import DetectorConfig
from jaxav.perception.rcnn import RCNNConfig


def get_config() -> DetectorConfig:
    rcnn = dataclasses.replace(
        RCNNConfig(), head_norm=True, head_negative_slope=0.1, refine_from_roi_feature=True, dropout_rate=0.2
    )
    return DetectorConfig(rcnn=rcnn)
