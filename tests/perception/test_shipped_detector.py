"""The shipped detectors (``checkpoints/cpu``, the closed loop's; ``checkpoints/cpu_kitti``,
the KITTI input protocol's on the sensor matched to real scans) on the first held-out
frames of their own validation split: stage 2 refines its proposals (issue 12). A model
whose refinement branch predicts the mean code, as the model shipped before that issue
did, leaves the mean 3D IoU of its true positives where their proposals had it and fails
here (gain 0.0004 on these 4 frames, against 0.072 for the model shipped with issue 12).
The two share their architecture, so ``predict`` compiles once."""

import pathlib

import jax
import pytest

from jaxav import checkpoint
from jaxav.data import dataset
from jaxav.perception import metrics, scoring
from train.config import TrainConfig

CHECKPOINTS = pathlib.Path(__file__).resolve().parents[2] / "checkpoints"
FRAMES = 4


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cpu", "cpu_kitti"])
def test_the_shipped_detectors_refined_boxes_beat_their_proposals(name):
    model_dir = CHECKPOINTS / name
    model = checkpoint.load_model(model_dir)
    record = checkpoint.load_model_record(model_dir)
    train_cfg = checkpoint.config_from_dict(TrainConfig, record["info"]["train_config"])
    source = scoring.FirstFrames(dataset.make_source(train_cfg.data, "val"), FRAMES)
    matches = scoring.match_source(model, source, train_cfg.data, 4, 0, jax.random.key(0))
    out = metrics.refinement_metrics(matches)
    assert sum(metrics.true_positive_mask(m).sum() for m in matches) >= 15  # enough cars to judge
    assert out["refine/iou_3d/gain"] > 0.03, out
    assert out["refine/improved"] > 0.6, out
