"""The detector that is trained and shipped: PointRCNN narrowed and thinned so that
training from scratch fits in two hours on a 2-core CPU; the paper's MC-dropout layers
(512, 1024, D = 256) and T = 6 passes are kept."""

from jaxav.perception.model import DetectorConfig
from jaxav.perception.rcnn import RCNNConfig
from jaxav.perception.rpn import BackboneConfig, RPNConfig


def get_config() -> DetectorConfig:
    return DetectorConfig(
        num_points=4096,
        backbone=BackboneConfig(
            num_points=(1024, 256, 64),
            radii=((0.5, 1.0), (1.0, 2.0), (2.0, 4.0)),
            num_neighbors=((16, 32), (16, 32), (16, 32)),
            mlps=(
                ((16, 16, 32), (16, 16, 32)),
                ((32, 32, 64), (32, 48, 64)),
                ((64, 64, 128), (64, 96, 128)),
            ),
            fp_mlps=((64, 64), (128, 128), (128, 128)),
        ),
        rpn=RPNConfig(
            cls_fc=(64,),
            reg_fc=(64,),
            nms_pre_train=512,
            nms_post_train=128,
            nms_pre_test=512,
            nms_post_test=64,
        ),
        rcnn=RCNNConfig(
            num_pool_points=128,
            xyz_up=(64, 64),
            sa_num_points=(64, 16),
            sa_radii=(0.3, 0.6),
            sa_num_neighbors=(16, 16),
            sa_mlps=((64, 64), (64, 128)),
            global_mlp=(128, 256),
            head_norm=True,
            head_negative_slope=0.1,
            refine_from_roi_feature=True,
            dropout_fc=(512, 1024, 256),
            dropout_rate=0.2,  # at the paper's 0.5 stage 2 barely refines (issue 12)
            cls_fc=(128,),
            reg_fc=(128,),
            aleatoric_fc=64,
            rois_per_frame=64,
        ),
        num_samples=6,
        max_detections=50,
    )
