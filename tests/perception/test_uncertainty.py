"""Uncertainty formulas (Eq. 2-4, 8, 9, 12-15) against NumPy on hand-made pass outputs."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxav.perception import uncertainty as U


def _passes(seed: int, t: int = 6, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    base = np.array([10.0, -3.0, -0.8, 3.9, 1.6, 1.5, 0.0])
    boxes = base + rng.normal(size=(t, k, 7)) * np.array([0.3, 0.2, 0.1, 0.2, 0.1, 0.05, 0.1])
    boxes[..., 6] += rng.uniform(-np.pi, np.pi, size=k)  # one heading per detection
    log_var = rng.normal(-3.0, 0.5, size=(t, k, 7))
    return boxes.astype(np.float32), log_var.astype(np.float32)


def _epistemic_oracle(boxes: np.ndarray) -> np.ndarray:
    """Sample variance with the centre rotated into the mean box frame (loops, float64)."""
    t, k, _ = boxes.shape
    out = np.zeros((k, 7))
    for j in range(k):
        b = boxes[:, j].astype(np.float64)
        yaw = np.arctan2(np.sin(b[:, 6]).mean(), np.cos(b[:, 6]).mean())
        c, s = np.cos(yaw), np.sin(yaw)
        d = b[:, :2] - b[:, :2].mean(0)
        lon, lat = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        dyaw = (b[:, 6] - yaw + np.pi) % (2 * np.pi) - np.pi
        out[j] = [np.mean(lon**2), np.mean(lat**2), *np.var(b[:, 2:6], 0), np.mean(dyaw**2)]
    return out


def test_mean_box_and_epistemic_variance_match_numpy():
    boxes, _ = _passes(0)
    mean = np.asarray(U.mean_box(jnp.asarray(boxes)))
    np.testing.assert_allclose(mean[:, :6], boxes[..., :6].mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(U.epistemic_variance(jnp.asarray(boxes))), _epistemic_oracle(boxes), rtol=1e-4, atol=1e-7)


def test_axis_aligned_epistemic_is_plain_sample_variance():
    boxes, _ = _passes(1)
    boxes[..., 6] = 0.01 * boxes[..., 6] / np.pi  # headings close to 0: box frame = LiDAR frame
    boxes[..., 6] -= boxes[..., 6].mean(0)
    np.testing.assert_allclose(np.asarray(U.epistemic_variance(jnp.asarray(boxes))), boxes.var(0), rtol=1e-3, atol=1e-7)


def test_heading_mean_and_variance_across_the_wrap():
    yaws = np.array([np.pi - 0.05, -np.pi + 0.05, np.pi - 0.1, -np.pi + 0.1], np.float32)
    boxes = np.zeros((4, 7), np.float32)
    boxes[:, 6] = yaws
    assert abs(abs(float(U.mean_box(jnp.asarray(boxes))[6])) - np.pi) < 1e-5
    np.testing.assert_allclose(U.epistemic_variance(jnp.asarray(boxes))[6], np.mean([0.05**2, 0.05**2, 0.1**2, 0.1**2]), rtol=1e-3)


def test_total_variance_is_sample_variance_plus_mean_aleatoric_variance():
    boxes, log_var = _passes(2)
    probs = U.binary_probs(jnp.full(boxes.shape[:2], 0.7))
    total = np.asarray(U.summarize(jnp.asarray(boxes), jnp.asarray(log_var), probs).total)  # Eq. 12
    np.testing.assert_allclose(total, _epistemic_oracle(boxes) + np.exp(log_var.astype(np.float64)).mean(0), rtol=1e-4)


def test_predictive_entropy_is_maximal_at_one_half():
    p = jnp.linspace(0.0, 1.0, 101)[None, :]  # one pass, 101 detections
    pe = np.asarray(U.predictive_entropy(U.binary_probs(p)))
    assert np.argmax(pe) == 50
    np.testing.assert_allclose(pe[50], np.log(2.0), rtol=1e-6)
    np.testing.assert_allclose(pe[[0, -1]], 0.0, atol=1e-7)
    q = np.asarray(p[0], np.float64)
    oracle = -(q * np.log(np.where(q > 0, q, 1)) + (1 - q) * np.log(np.where(q < 1, 1 - q, 1)))
    np.testing.assert_allclose(pe, oracle, atol=1e-6)


def test_mutual_information_is_zero_when_passes_agree_and_at_most_pe():
    agree = U.binary_probs(jnp.full((6, 3), 0.3))
    np.testing.assert_allclose(U.mutual_information(agree), 0.0, atol=1e-6)
    np.testing.assert_allclose(U.predictive_entropy(agree), -(0.3 * np.log(0.3) + 0.7 * np.log(0.7)), rtol=1e-5)
    rng = np.random.default_rng(3)
    logits = rng.normal(size=(8, 50, 4)) * rng.uniform(0, 5, size=(1, 50, 1))
    probs = jax.nn.softmax(jnp.asarray(logits, jnp.float32), -1)
    pe, mi = np.asarray(U.predictive_entropy(probs)), np.asarray(U.mutual_information(probs))
    p = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    pbar = p.mean(0)
    pe_np = -np.sum(pbar * np.log(pbar), -1)
    mi_np = pe_np + np.mean(np.sum(p * np.log(p), -1), 0)
    np.testing.assert_allclose(pe, pe_np, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(mi, mi_np, rtol=1e-3, atol=1e-5)
    assert np.all(mi <= pe + 1e-6) and np.all(mi >= 0) and np.all(pe <= np.log(4) + 1e-6)
    # Passes that disagree completely: PE = MI = log 2.
    split = U.binary_probs(jnp.array([0.0, 1.0, 0.0, 1.0]))
    np.testing.assert_allclose([U.predictive_entropy(split), U.mutual_information(split)], np.log(2.0), rtol=1e-6)


def test_summarize_collects_every_term():
    boxes, log_var = _passes(4)
    probs = U.binary_probs(jnp.asarray(np.random.default_rng(4).uniform(size=(6, 5)), jnp.float32))
    s = U.summarize(jnp.asarray(boxes), jnp.asarray(log_var), probs)
    assert s.box.shape == (5, 7) and s.prob.shape == (5, 2) and s.entropy.shape == (5,)
    np.testing.assert_allclose(s.total, s.epistemic + s.aleatoric)
    np.testing.assert_allclose(s.mutual_info, U.mutual_information(probs))


def _rot(yaw: float) -> np.ndarray:
    return np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])


def test_spatial_terms_and_rotated_covariance_against_numpy():
    box = np.array([12.0, 4.0, -0.7, 4.0, 1.8, 1.5, 0.6])
    var = np.array([0.09, 0.04, 0.01, 0.16, 0.01, 0.01, 0.0025])
    ego = np.array([100.0, -5.0, 0.4])
    s = U.spatial_uncertainty(jnp.asarray(box), jnp.asarray(var), jnp.asarray(ego), k=2.0)
    d_a = np.sqrt(0.16 / 4 + 0.9**2 * 0.0025)
    d_b = np.sqrt(0.01 / 4 + 2.0**2 * 0.0025)
    np.testing.assert_allclose([s.sigma_lon, s.sigma_lat, s.delta_a, s.delta_b], [0.3, 0.2, d_a, d_b], rtol=1e-5)
    np.testing.assert_allclose([s.l_a, s.l_b], [2.0 + 2 * d_a, 0.9 + 2 * d_b], rtol=1e-5)
    np.testing.assert_allclose(s.center, _rot(0.4) @ box[:2] + ego[:2], rtol=1e-6)
    np.testing.assert_allclose(s.yaw, 1.0, rtol=1e-6)
    oracle = _rot(1.0) @ np.diag([0.09 + d_a**2, 0.04 + d_b**2]) @ _rot(1.0).T
    np.testing.assert_allclose(s.cov, oracle, rtol=1e-5, atol=1e-7)
    # Without an ego pose the LiDAR frame is kept; k defaults to the nominal extents.
    s0 = U.spatial_uncertainty(jnp.asarray(box), jnp.asarray(var))
    np.testing.assert_allclose(s0.center, box[:2])
    np.testing.assert_allclose([s0.l_a, s0.l_b], [2.0, 0.9])
    np.testing.assert_allclose(s0.cov, _rot(0.6) @ np.diag([0.09 + d_a**2, 0.04 + d_b**2]) @ _rot(0.6).T, rtol=1e-5, atol=1e-7)


def test_spatial_uncertainty_broadcasts_over_detections():
    boxes, log_var = _passes(5)
    s = U.summarize(jnp.asarray(boxes), jnp.asarray(log_var), U.binary_probs(jnp.full((6, 5), 0.9)))
    sp = U.spatial_uncertainty(s.box, s.total, jnp.array([1.0, 2.0, 0.3]))
    assert sp.cov.shape == (5, 2, 2) and sp.sigma_lon.shape == (5,)
    np.testing.assert_allclose(sp.cov, np.swapaxes(np.asarray(sp.cov), -1, -2), rtol=1e-6)
    assert np.all(np.linalg.eigvalsh(np.asarray(sp.cov, np.float64)) > 0)


def test_covariance_matches_monte_carlo_corners():
    """Sample box centre (box frame), size and heading; every corner's world position has
    the variance u^T cov u along each box axis u, to first order in the heading error."""
    box = np.array([5.0, -2.0, 0.0, 4.0, 1.8, 1.5, 0.8])
    var = np.array([0.04, 0.02, 0.0, 0.09, 0.01, 0.0, 0.0004])
    s = U.spatial_uncertainty(jnp.asarray(box), jnp.asarray(var))
    rng = np.random.default_rng(6)
    n = 400_000
    e = rng.normal(size=(n, 5)) * np.sqrt(var[[0, 1, 3, 4, 6]])
    yaw = box[6] + e[:, 4]
    axes = _rot(box[6])  # columns: longitudinal and lateral unit vectors
    centre = box[:2] + e[:, :2] @ axes.T
    for sx, sy in [(1, 1), (-1, 1), (-1, -1), (1, -1)]:
        local = np.stack([sx * (box[3] + e[:, 2]) / 2, sy * (box[4] + e[:, 3]) / 2], -1)
        c, si = np.cos(yaw), np.sin(yaw)
        corner = centre + np.stack([c * local[:, 0] - si * local[:, 1], si * local[:, 0] + c * local[:, 1]], -1)
        for u in axes.T:
            np.testing.assert_allclose(np.var(corner @ u), u @ np.asarray(s.cov) @ u, rtol=0.02)
    # Centre only (no size or heading variance): the full 2x2 covariance of the centre.
    var_c = var * np.array([1, 1, 0, 0, 0, 0, 0])
    s_c = U.spatial_uncertainty(jnp.asarray(box), jnp.asarray(var_c), jnp.array([3.0, 1.0, -1.2]))
    world = (centre @ _rot(-1.2).T)
    np.testing.assert_allclose(np.cov(world.T), s_c.cov, rtol=0.02, atol=2e-4)
