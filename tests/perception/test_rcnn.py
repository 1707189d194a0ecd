"""Stage 2: canonical coding, RoI pooling and targets against NumPy; the stochastic head."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxav import geometry as G
from jaxav.config import ConfigError, load_config
from jaxav.perception import rcnn


def _boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.concatenate(
        [rng.uniform(-20, 20, (n, 2)), rng.uniform(-1.5, 0, (n, 1)), rng.uniform([3, 1.4, 1.3], [5, 2, 1.8], (n, 3)), rng.uniform(-np.pi, np.pi, (n, 1))],
        -1,
    ).astype(np.float32)


def test_fold_heading():
    yaw = jnp.array([0.0, 1.0, 2.0, -2.0, np.pi, -np.pi / 2, 3 * np.pi / 2 - 0.1])
    np.testing.assert_allclose(rcnn.fold_heading(yaw), [0.0, 1.0, 2.0 - np.pi, np.pi - 2.0, 0.0, -np.pi / 2, 0.5 * np.pi - 0.1], atol=1e-6)


def test_roi_frame_and_code_round_trip():
    rng = np.random.default_rng(0)
    rois = _boxes(rng, 40)
    boxes = rois + rng.normal(size=(40, 7)).astype(np.float32) * [0.5, 0.5, 0.2, 0.2, 0.1, 0.1, 0.3]
    boxes[:10, 6] += np.pi  # flipped headings fold back
    local = rcnn.boxes_to_roi_frame(jnp.asarray(boxes), jnp.asarray(rois))
    assert np.all(np.abs(np.asarray(local[:, 6])) <= np.pi / 2)
    code = rcnn.encode_roi_boxes(local, jnp.asarray(rois))
    diag = np.hypot(rois[:, 3], rois[:, 4])
    np.testing.assert_allclose(code[:, :2], np.asarray(local[:, :2]) / diag[:, None], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(code[:, 3:6], np.log(boxes[:, 3:6] / rois[:, 3:6]), rtol=1e-4, atol=1e-5)
    back = np.asarray(rcnn.roi_local_to_lidar(rcnn.decode_roi_local(code, jnp.asarray(rois)), jnp.asarray(rois)))
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], rtol=1e-4, atol=1e-4)
    # Same footprint: headings agree modulo pi.
    np.testing.assert_allclose(rcnn.fold_heading(jnp.asarray(back[:, 6] - boxes[:, 6])), 0.0, atol=1e-5)
    np.testing.assert_allclose(G.bev_iou(jnp.asarray(back), jnp.asarray(boxes)), 1.0, atol=1e-4)

    # Against a constant size anchor the size codes are the box's alone, whatever its RoI's size.
    anchor = (3.9, 1.6, 1.56)
    code = rcnn.encode_roi_boxes(local, jnp.asarray(rois), anchor)
    np.testing.assert_allclose(code[:, 3:6], np.log(boxes[:, 3:6] / np.asarray(anchor)), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(code[:, :3], rcnn.encode_roi_boxes(local, jnp.asarray(rois))[:, :3], rtol=1e-6)
    back = np.asarray(rcnn.decode_roi_local(code, jnp.asarray(rois), anchor))
    np.testing.assert_allclose(back, np.asarray(local), rtol=1e-4, atol=1e-4)


def test_pool_points_against_numpy():
    rng = np.random.default_rng(1)
    rois = np.array([[0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.6], [5.0, 5.0, 0.0, 3.0, 1.5, 1.5, -0.3], [50, 50, 0, 4, 2, 1.5, 0]], np.float32)
    xyz = rng.uniform([-3, -3, -1], [7, 7, 1], (3000, 3)).astype(np.float32)
    valid = rng.uniform(size=3000) < 0.8
    extra = rng.normal(size=(3000, 2)).astype(np.float32)
    feats = rng.normal(size=(3000, 4)).astype(np.float32)
    s, margin = 64, 0.3
    p_xyz, p_extra, p_feats, nonempty = rcnn.pool_points(*map(jnp.asarray, (xyz, extra, feats, valid, rois)), s, margin)
    np.testing.assert_array_equal(nonempty, [True, True, False])
    for r, b in enumerate(rois[:2].astype(np.float64)):
        c, si = np.cos(b[6]), np.sin(b[6])
        d = xyz - b[:3]
        loc = np.stack([c * d[:, 0] + si * d[:, 1], -si * d[:, 0] + c * d[:, 1], d[:, 2]], -1)
        hits = np.flatnonzero(valid & np.all(np.abs(loc) <= b[3:6] / 2 + margin, -1))
        take = hits[np.arange(s) % len(hits)]  # first s in index order, cyclic when fewer
        np.testing.assert_allclose(p_xyz[r], loc[take], atol=1e-5)
        np.testing.assert_allclose(p_extra[r], extra[take])
        np.testing.assert_allclose(p_feats[r], feats[take])
    assert len(np.flatnonzero(valid & np.all(np.abs(xyz - rois[1, :3]) <= 0.5, -1))) > 0
    assert np.all(np.asarray(p_xyz[2]) == 0) and np.all(np.asarray(p_feats[2]) == 0)


def test_roi_targets_sampling_and_labels():
    cfg = rcnn.RCNNConfig(rois_per_frame=32, fg_fraction=0.25)
    rng = np.random.default_rng(2)
    gt = _boxes(rng, 4)
    gt_valid = np.array([True, True, True, False])
    near = np.repeat(gt[:3], 6, 0) + rng.normal(size=(18, 7)).astype(np.float32) * [0.2, 0.2, 0.05, 0.1, 0.05, 0.05, 0.05]
    rois = np.concatenate([near, _boxes(rng, 30)])
    roi_valid = np.ones(48, bool)
    roi_valid[-5:] = False
    targets = jax.jit(rcnn.roi_targets, static_argnums=5)
    args = tuple(map(jnp.asarray, (rois, roi_valid, gt, gt_valid)))
    t = targets(jax.random.key(0), *args, cfg)
    assert t.rois.shape == (32, 7) and np.all(t.valid)
    iou = np.asarray(G.iou_3d_matrix(t.rois, jnp.asarray(gt)))[:, :3]
    np.testing.assert_allclose(t.iou, iou.max(-1), atol=1e-5)
    fg = np.asarray(t.iou) >= cfg.reg_fg_threshold
    near_fg = np.asarray(G.iou_3d_matrix(jnp.asarray(near), jnp.asarray(gt))).max(-1) >= cfg.reg_fg_threshold
    assert near_fg.sum() >= 8 and fg.sum() == 8  # enough foreground: exactly the quota of 32 * 0.25
    np.testing.assert_array_equal(t.reg_mask, fg)
    expected = np.clip((np.asarray(t.iou) - 0.45) / 0.15, 0, 1)
    np.testing.assert_allclose(t.cls, expected, atol=1e-5)
    matched = gt[iou.argmax(-1)]
    np.testing.assert_allclose(t.local_box, rcnn.boxes_to_roi_frame(jnp.asarray(matched), t.rois), atol=1e-5)
    np.testing.assert_allclose(t.code, rcnn.encode_roi_boxes(t.local_box, t.rois), atol=1e-5)
    # With a constant size anchor the size targets are the matched boxes' own log sizes.
    anchor = (3.9, 1.6, 1.56)
    t = targets(jax.random.key(0), *args, dataclasses.replace(cfg, size_anchor=anchor))
    np.testing.assert_allclose(t.code[:, 3:6], np.log(np.asarray(t.local_box)[:, 3:6] / anchor), atol=1e-5)
    # The same key draws the same RoIs; another key another sample.
    again = targets(jax.random.key(0), *args, cfg)
    np.testing.assert_array_equal(again.rois, t.rois)
    other = targets(jax.random.key(1), *args, cfg)
    assert not np.array_equal(other.rois, t.rois)


def test_head_dropout_passes():
    cfg = load_config("configs/detector/tiny.py").rcnn
    model = rcnn.RCNN(cfg, 32, rngs=nnx.Rngs(0))
    feat = jax.random.normal(jax.random.key(1), (2, 5, cfg.global_mlp[-1]))
    untrained = nnx.jit(lambda model, feat: model.head(feat, None))(model, feat)
    np.testing.assert_array_equal(untrained.code, 0.0)  # zero-initialised: an untrained head returns the RoI
    model.reg_out.kernel[...] = jax.random.normal(jax.random.key(2), model.reg_out.kernel.shape)

    @nnx.jit
    def run(model, feat, keys):
        det = model.head(feat, None)
        return det, jax.vmap(lambda k: model.head(feat, k))(keys)

    keys = jax.random.split(jax.random.key(4), 6).at[1].set(jax.random.split(jax.random.key(4), 6)[0])
    det, passes = run(model, feat, keys)
    assert det.cls_logit.shape == (2, 5) and det.code.shape == (2, 5, 7) and det.log_var.shape == (2, 5, 7)
    assert passes.cls_logit.shape == (6, 2, 5) and passes.log_var.shape == (6, 2, 5, 7)
    codes = np.asarray(passes.code)
    np.testing.assert_array_equal(codes[0], codes[1])  # same key, same pass
    assert not np.allclose(codes[0], codes[2]) and not np.allclose(codes[2], det.code)
    lo, hi = cfg.log_var_range
    assert np.all((np.asarray(passes.log_var) >= lo) & (np.asarray(passes.log_var) <= hi))
    # The firing fractions of the five head layers.
    assert det.active.shape == (len(rcnn.HEAD_LAYERS),)
    assert np.all((np.asarray(det.active) > 0.0) & (np.asarray(det.active) <= 1.0))


def test_refine_feature_dropout_varies_the_refinement_between_passes_only():
    """``refine_feature_dropout`` (a rate) drops units of the RoI feature where the refinement
    branch reads it, with a key of its own: without a key the head is the one without
    the option (same weights), and with keys the passes' refinement codes spread more
    while the classification (which never reads that path) is unchanged."""
    base = load_config("configs/detector/tiny.py").rcnn  # refines from the RoI feature
    plain = rcnn.RCNN(base, 32, rngs=nnx.Rngs(0))
    plain.reg_out.kernel[...] = jax.random.normal(jax.random.key(2), plain.reg_out.kernel.shape)
    dropped = rcnn.RCNN(dataclasses.replace(base, refine_feature_dropout=0.3), 32, rngs=nnx.Rngs(0))
    nnx.update(dropped, nnx.state(plain))
    feat = jax.random.normal(jax.random.key(1), (2, 5, base.global_mlp[-1]))
    keys = jax.random.split(jax.random.key(4), 8)

    def passes(model):
        return nnx.jit(lambda m: (m.head(feat, None), jax.vmap(lambda k: m.head(feat, k))(keys)))(model)

    (det_a, out_a), (det_b, out_b) = passes(plain), passes(dropped)
    np.testing.assert_array_equal(det_a.code, det_b.code)
    np.testing.assert_array_equal(out_a.cls_logit, out_b.cls_logit)
    assert float(np.var(np.asarray(out_b.code), 0).mean()) > 1.2 * float(np.var(np.asarray(out_a.code), 0).mean())
    with pytest.raises(ConfigError, match="refine_feature_dropout"):
        rcnn.RCNNConfig(refine_feature_dropout=0.3)
    with pytest.raises(ConfigError, match="refine_feature_dropout"):
        dataclasses.replace(base, refine_feature_dropout=1.0)


def test_size_anchor_is_none_or_three_positive_lengths():
    assert rcnn.RCNNConfig(size_anchor=(3.9, 1.6, 1.56)).size_anchor == (3.9, 1.6, 1.56)
    for bad in ((3.9, 1.6), (3.9, 0.0, 1.56)):
        with pytest.raises(ConfigError, match="size_anchor"):
            rcnn.RCNNConfig(size_anchor=bad)


def test_firing_fraction_counts_units_positive_for_some_input():
    x = jnp.asarray([[[-1.0, 0.0, 2.0, -3.0]], [[-1.0, 0.0, -2.0, 0.5]]])  # [2, 1, 4]: units 2 and 3 fire
    assert float(rcnn.firing_fraction(x)) == 0.5
    assert float(rcnn.firing_fraction(-jnp.abs(x))) == 0.0

    x = jnp.ones((20000,))
    kept = rcnn.dropout(x, jax.random.key(5), 0.5)
    assert abs(float(jnp.mean(kept == 0)) - 0.5) < 0.02 and abs(float(kept.mean()) - 1.0) < 0.03
