"""Probabilistic PointRCNN: the two-stage LiDAR car detector and its uncertainty.

``PointRCNN(cfg, rngs)`` is the Flax NNX model (``init_model(cfg, key)`` builds one in
one jit call); ``predict(model, points, valid, key,
num_samples=T)`` runs stage 1 once and the MC-dropout stage-2 head over T keys in one
jit call and returns ``Detections`` with the mean box, epistemic / aleatoric / total
variance (Eq. 2-4, 12), mean class probability, predictive entropy (Eq. 8) and mutual
information (Eq. 9). ``spatial_uncertainty`` is the Eq. 13-15 form handed to the
planner. Training losses are in ``losses``, evaluation metrics in ``metrics``.
"""

from jaxav.perception import losses, metrics, pointnet2, rcnn, rpn, uncertainty
from jaxav.perception.model import Detections, DetectorConfig, PointRCNN, detect, init_model, predict
from jaxav.perception.uncertainty import BoxUncertainty, SpatialUncertainty, spatial_uncertainty

__all__ = [
    "BoxUncertainty", "Detections", "DetectorConfig", "PointRCNN", "SpatialUncertainty", "detect", "init_model", "losses", "metrics",
    "pointnet2", "predict", "rcnn", "rpn", "spatial_uncertainty", "uncertainty",
]
