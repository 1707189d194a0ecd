"""The Probabilistic PointRCNN and its inference with uncertainty.

``predict`` runs stage 1 (backbone, proposals), the RoI pooling and the RoI encoder once,
then the stochastic stage-2 head for T dropout keys with ``jax.vmap``, all in one jit
call; the T passes are reduced by ``uncertainty.summarize`` (Eq. 2-4, 8, 9, 12) and the
mean boxes go through a final rotated NMS to a fixed number of detections.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx, struct

from jaxav import geometry
from jaxav.perception import rcnn as rcnn_lib
from jaxav.perception import uncertainty
from jaxav.perception.rpn import RPN, BackboneConfig, RPNConfig


@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    """The detector (hashable: a jit static argument). Defaults are the published
    PointRCNN sizes (``configs/detector/paper.py``)."""

    num_points: int = 16384  # points per frame fed to the network
    point_features: int = 1  # per-point inputs after xyz (the intensity)
    backbone: BackboneConfig = BackboneConfig()
    rpn: RPNConfig = RPNConfig()
    rcnn: rcnn_lib.RCNNConfig = rcnn_lib.RCNNConfig()
    num_samples: int = 6  # T, MC-dropout passes at inference
    score_threshold: float = 0.1  # minimum mean car probability of a detection
    nms_threshold: float = 0.1  # BEV IoU of the final NMS on the mean boxes
    max_detections: int = 100


class PointRCNN(nnx.Module):
    """Stage 1 (``rpn``) and stage 2 (``rcnn``)."""

    def __init__(self, cfg: DetectorConfig, *, rngs: nnx.Rngs):
        self.cfg = cfg
        self.rpn = RPN(cfg.backbone, cfg.rpn, cfg.point_features, rngs=rngs)
        self.rcnn = rcnn_lib.RCNN(cfg.rcnn, self.rpn.backbone.out_channels, rngs=rngs)


def init_model(cfg: DetectorConfig, key: jax.Array) -> PointRCNN:
    """A freshly initialised ``PointRCNN(cfg, rngs=nnx.Rngs(key))``, built in one jit call
    (eager initialisation dispatches, and compiles, every layer's initialiser on its own:
    tens of seconds on a CPU)."""
    graphdef, _ = nnx.split(nnx.eval_shape(lambda: PointRCNN(cfg, rngs=nnx.Rngs(0))))
    return nnx.merge(graphdef, jax.jit(lambda k: nnx.state(PointRCNN(cfg, rngs=nnx.Rngs(k))))(key))


@struct.dataclass
class Detections:
    """Detections of a batch with their uncertainty, fixed capacity ``K``; box
    variances follow the box-frame convention of ``uncertainty.py``."""

    box: jax.Array  # [B, K, 7] mean box of the T passes (Eq. 2), LiDAR frame
    score: jax.Array  # [B, K] mean car probability
    epistemic: jax.Array  # [B, K, 7] epistemic variance (Eq. 3-4)
    aleatoric: jax.Array  # [B, K, 7] mean of exp(log sigma^2) over the passes
    total: jax.Array  # [B, K, 7] total variance (Eq. 12)
    entropy: jax.Array  # [B, K] predictive entropy (Eq. 8)
    mutual_info: jax.Array  # [B, K] mutual information (Eq. 9)
    roi: jax.Array  # [B, K, 7] the stage-1 proposal each detection refines
    valid: jax.Array  # [B, K]


def stage2_passes(
    model: PointRCNN, points: jax.Array, valid: jax.Array, key: jax.Array, num_samples: int
) -> tuple[rcnn_lib.PooledRoIs, jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """Stage 1 and the RoI encoder once, then ``num_samples`` head passes: returns
    ``(pooled, rois [B, R, 7], roi_valid [B, R], boxes [T, B, R, 7], log_var
    [T, B, R, 7], prob [T, B, R])``."""
    prop = model.rpn(points, valid, training=False)
    seg = jax.nn.sigmoid(prop.cls_logit)
    pooled = rcnn_lib.pool(model.cfg.rcnn, points[..., :3], seg, prop.features, valid, prop.rois)
    roi_feature = model.rcnn.encode(pooled)
    out = jax.vmap(lambda k: model.rcnn.head(roi_feature, k))(jax.random.split(key, num_samples))
    boxes = rcnn_lib.roi_local_to_lidar(rcnn_lib.decode_roi_local(out.code, prop.rois, model.cfg.rcnn.size_anchor), prop.rois)
    return pooled, prop.rois, prop.roi_valid, boxes, out.log_var, jax.nn.sigmoid(out.cls_logit)


def detect(model: PointRCNN, points: jax.Array, valid: jax.Array, key: jax.Array, num_samples: int) -> Detections:
    """Detections with uncertainty of a batch of clouds ``points [B, N, 3 + C]`` (valid
    ``[B, N]``) from ``num_samples`` (T) MC-dropout passes of the stage-2 head, keyed by
    ``key``. ``predict`` is this function jitted (one jit call); call ``detect`` itself
    inside another trace, on a model merged there (``nnx.merge``). Proposals with no pooled point, or a mean probability below
    ``score_threshold``, are dropped; the rest go through a BEV NMS."""
    cfg = model.cfg
    pooled, rois, roi_valid, boxes, log_var, prob = stage2_passes(model, points, valid, key, num_samples)
    u = uncertainty.summarize(boxes, log_var, uncertainty.binary_probs(prob))
    score = u.prob[..., 1]
    keep = roi_valid & pooled.nonempty & (score >= cfg.score_threshold)
    idx, ok = jax.vmap(lambda b, s, v: geometry.nms(b, s, v, cfg.nms_threshold, cfg.max_detections))(u.box, score, keep)

    def take(x: jax.Array) -> jax.Array:
        picked = jnp.take_along_axis(x, idx.reshape(idx.shape + (1,) * (x.ndim - 2)), 1)
        return jnp.where(ok.reshape(ok.shape + (1,) * (x.ndim - 2)), picked, 0)

    return Detections(
        box=take(u.box),
        score=take(score),
        epistemic=take(u.epistemic),
        aleatoric=take(u.aleatoric),
        total=take(u.total),
        entropy=take(u.entropy),
        mutual_info=take(u.mutual_info),
        roi=take(rois),
        valid=ok,
    )


predict = nnx.jit(detect, static_argnames=("num_samples",))
