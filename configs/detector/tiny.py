"""A tiny detector for tests: a few hundred points and narrow layers; compiles and runs
in seconds on a CPU."""

from jaxav.perception.model import DetectorConfig
from jaxav.perception.rcnn import RCNNConfig
from jaxav.perception.rpn import BackboneConfig, RPNConfig


def get_config() -> DetectorConfig:
    return DetectorConfig(
        num_points=256,
        backbone=BackboneConfig(
            num_points=(64, 16),
            radii=((0.5, 1.0), (1.0, 2.0)),
            num_neighbors=((8, 16), (8, 16)),
            mlps=(((8, 16), (8, 16)), ((16, 32), (16, 32))),
            fp_mlps=((32,), (32,)),
        ),
        rpn=RPNConfig(
            cls_fc=(32,),
            reg_fc=(32,),
            nms_pre_train=128,
            nms_post_train=32,
            nms_threshold_train=0.7,
            nms_pre_test=128,
            nms_post_test=32,
            nms_threshold_test=0.7,
        ),
        rcnn=RCNNConfig(
            num_pool_points=32,
            xyz_up=(32, 32),
            sa_num_points=(16,),
            sa_radii=(0.4,),
            sa_num_neighbors=(8,),
            sa_mlps=((32, 32),),
            global_mlp=(32, 64),
            head_norm=True,
            head_negative_slope=0.1,
            refine_from_roi_feature=True,
            dropout_fc=(64, 128, 64),
            dropout_rate=0.1,  # the paper uses 0.5; these narrow layers overfit in 160 steps with 0.1 (tests/perception/test_model.py)
            cls_fc=(32,),
            reg_fc=(32,),
            aleatoric_fc=16,
            rois_per_frame=16,
        ),
        num_samples=4,
        max_detections=16,
    )
