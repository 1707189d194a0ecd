"""The whole detector: configurations, inference with T MC-dropout passes in one jit
call (its invariants on an untrained model), and a tiny model that overfits two
simulated frames and then finds their cars."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from jaxav import geometry as G
from jaxav.config import load_config
from jaxav.perception.losses import detector_loss
from jaxav.perception.model import DetectorConfig, PointRCNN, init_model, predict

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "configs" / "detector"
OVERFIT_STEPS = 200


@pytest.mark.parametrize("name", ["tiny", "cpu", "paper"])
def test_configurations_build(name):
    cfg = load_config(CONFIGS / f"{name}.py")
    assert isinstance(cfg, DetectorConfig)
    hash(cfg)  # a jit static argument
    model = nnx.eval_shape(lambda: PointRCNN(cfg, rngs=nnx.Rngs(0)))
    num_params = sum(x.size for x in jax.tree.leaves(nnx.state(model, nnx.Param)))
    assert num_params > 10_000
    assert cfg.rcnn.dropout_fc[:2] == ((64, 128) if name == "tiny" else (512, 1024))


def _frame(rng: np.random.Generator, n: int, boxes: np.ndarray) -> np.ndarray:
    """A simulated scan ``[n, 4]``: points on the box faces that face the sensor at the
    origin (intensity 0.6), the rest on the ground 1.73 m below it (intensity 0.3)."""
    parts = []
    per = (3 * n // 4) // len(boxes)
    for b in boxes:
        u = rng.uniform(-0.5, 0.5, (4 * per, 3))
        axis = rng.integers(0, 2, 4 * per)  # a face normal to the box's x or y axis
        side = np.where(rng.uniform(size=4 * per) < 0.5, -0.5, 0.5)
        u[np.arange(4 * per), axis] = side
        c, s = np.cos(b[6]), np.sin(b[6])
        rot = np.array([[c, -s], [s, c]])
        normal = np.zeros((4 * per, 2))
        normal[np.arange(4 * per), axis] = np.sign(side)
        facing = (normal @ rot.T) @ b[:2] < 0
        local = (u * b[3:6])[facing][:per]
        parts.append(np.concatenate([local[:, :2] @ rot.T + b[:2], local[:, 2:] + b[2]], -1))
    obj = np.concatenate(parts)
    ground = np.concatenate([rng.uniform([-20, -12], [20, 12], (n - len(obj), 2)), np.full((n - len(obj), 1), -1.73)], -1)
    intensity = np.concatenate([np.full(len(obj), 0.6), np.full(len(ground), 0.3)])
    points = np.concatenate([np.concatenate([obj, ground]), intensity[:, None]], -1)
    return points[rng.permutation(n)].astype(np.float32)


def _batch(cfg: DetectorConfig) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Points, point mask, GT boxes and GT mask of two frames with 3 and 2 cars."""
    rng = np.random.default_rng(0)
    gt = np.array(
        [
            [[8.0, 3.0, -0.95, 3.9, 1.6, 1.55, 0.4], [-6.0, -4.0, -0.95, 4.3, 1.7, 1.5, 2.0], [5.0, -6.0, -0.9, 4.0, 1.6, 1.6, -1.2]],
            [[10.0, -2.0, -0.95, 4.0, 1.6, 1.5, -0.2], [-5.0, 5.0, -0.95, 3.8, 1.6, 1.6, 1.3], [0.0] * 7],
        ],
        np.float32,
    )
    gt_valid = np.array([[True, True, True], [True, True, False]])
    points = np.stack([_frame(rng, cfg.num_points, g[v]) for g, v in zip(gt, gt_valid)])
    return jnp.asarray(points), jnp.ones(points.shape[:2], bool), jnp.asarray(gt), jnp.asarray(gt_valid)


@pytest.mark.slow
def test_untrained_model_predicts_with_uncertainty_in_one_call():
    """The invariants of ``predict`` on the detections of an untrained model (whose
    zero-initialised refinement layer is given random weights, so that the passes
    differ in their boxes too)."""
    cfg = load_config(CONFIGS / "tiny.py")
    points, valid, _, _ = _batch(cfg)
    model = init_model(cfg, jax.random.key(0))
    model.rcnn.reg_out.kernel[...] = 0.1 * jax.random.normal(jax.random.key(3), model.rcnn.reg_out.kernel.shape)
    det = predict(model, points, valid, jax.random.key(7), num_samples=cfg.num_samples)
    assert det.box.shape == (2, cfg.max_detections, 7) and det.total.shape == (2, cfg.max_detections, 7)
    ok = np.asarray(det.valid)
    assert ok.sum(1).min() >= 2  # something to check in each frame
    assert np.all(np.asarray(det.epistemic)[ok] > 0) and np.all(np.asarray(det.aleatoric)[ok] > 0)
    np.testing.assert_allclose(det.total, det.epistemic + det.aleatoric, rtol=1e-6)
    assert np.all(np.asarray(det.mutual_info)[ok] <= np.asarray(det.entropy)[ok] + 1e-6)
    assert np.all(np.asarray(det.mutual_info)[ok] >= -1e-6)
    assert np.all(np.asarray(det.box)[~ok] == 0)
    # The same key reproduces the passes; another key draws other dropout masks.
    again = predict(model, points, valid, jax.random.key(7), num_samples=cfg.num_samples)
    np.testing.assert_array_equal(again.epistemic, det.epistemic)
    other = predict(model, points, valid, jax.random.key(8), num_samples=cfg.num_samples)
    assert not np.allclose(other.epistemic[ok], det.epistemic[ok])


@pytest.mark.slow
def test_tiny_model_overfits_two_frames():
    cfg = load_config(CONFIGS / "tiny.py")
    points, valid, gt_boxes, gt_valid = _batch(cfg)
    model = init_model(cfg, jax.random.key(0))
    steps = OVERFIT_STEPS
    # The PointRCNN recipe: AdamW with a one-cycle schedule and gradient clipping at 1.
    schedule = optax.cosine_onecycle_schedule(steps, 3e-3, 0.3, 10.0, 100.0)
    tx = optax.chain(optax.clip_by_global_norm(1.0), optax.adamw(schedule, weight_decay=1e-3))
    optimizer = nnx.Optimizer(model, tx, wrt=nnx.Param)

    @nnx.jit
    def train_step(model, optimizer, key):
        loss_fn = nnx.value_and_grad(detector_loss, has_aux=True)
        (_, metrics), grads = loss_fn(model, points, valid, gt_boxes, gt_valid, key)
        optimizer.update(model, grads)
        return metrics

    history = [train_step(model, optimizer, jax.random.key(i)) for i in range(steps)]
    box_loss = [float(m["rpn_cls"] + m["rpn_reg"] + m["rcnn_reg"]) for m in history]
    assert all(np.isfinite(float(m["loss"])) for m in history)
    assert np.mean(box_loss[-10:]) < 0.2 * np.mean(box_loss[:3])

    det = predict(model, points, valid, jax.random.key(7), num_samples=cfg.num_samples)
    for b in range(2):
        gt = gt_boxes[b][gt_valid[b]]
        iou = np.where(np.asarray(det.valid[b])[None], np.asarray(G.bev_iou_matrix(gt, det.box[b])), 0.0)
        assert np.all(iou.max(1) > 0.5), iou.max(1)  # every car found
        assert np.all(np.asarray(det.score[b])[iou.argmax(1)] > 0.6)
