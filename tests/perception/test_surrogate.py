"""The perception surrogate: geometric occlusion against a brute-force ray oracle, the
residual composition against ``metrics.box_residuals``, a fit on synthetic matches with
a known error law that ``perceive`` reproduces (detection rate, residual bias and
spread per distance bin, false-positive count), the file round trip and jit + vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxav.perception import metrics
from jaxav.perception import surrogate as S

BEV_RANGE = (0.0, -40.0, 70.4, 40.0)
FP_RATE = 1.5  # false positives per synthetic frame


def _angle(x: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * x))


def _corners(box: np.ndarray) -> np.ndarray:
    c, s = np.cos(box[6]), np.sin(box[6])
    local = 0.5 * box[3:5] * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]])
    return local @ np.array([[c, -s], [s, c]]).T + box[:2]


def _ray_hits(theta: float, polygon: np.ndarray) -> bool:
    """Whether the half-line from the origin at bearing ``theta`` crosses an edge of
    ``polygon [4, 2]``."""
    d = np.array([np.cos(theta), np.sin(theta)])
    for p, q in zip(polygon, np.roll(polygon, -1, 0)):
        e = q - p
        denom = d[0] * e[1] - d[1] * e[0]
        if abs(denom) < 1e-12:
            continue
        t = (p[0] * e[1] - p[1] * e[0]) / denom  # along the ray
        u = (p[0] * d[1] - p[1] * d[0]) / denom  # along the edge
        if t >= 0.0 and 0.0 <= u <= 1.0:
            return True
    return False


def _oracle(boxes: np.ndarray, valid: np.ndarray, num_rays: int) -> np.ndarray:
    """Brute force: every bearing of every box cast against the polygons of the nearer
    valid boxes."""
    distance = np.hypot(boxes[:, 0], boxes[:, 1])
    out = np.zeros(len(boxes))
    for i in np.flatnonzero(valid):
        centre = np.arctan2(boxes[i, 1], boxes[i, 0])
        corners = _corners(boxes[i])
        rel = _angle(np.arctan2(corners[:, 1], corners[:, 0]) - centre)
        rays = centre + rel.min() + (np.arange(num_rays) + 0.5) / num_rays * (rel.max() - rel.min())
        nearer = [j for j in np.flatnonzero(valid) if distance[j] < distance[i]]
        out[i] = np.mean([any(_ray_hits(t, _corners(boxes[j])) for j in nearer) for t in rays])
    return out


def _car(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    return np.array([x, y, -0.9, 4.0, 1.8, 1.5, yaw])


def test_occluded_fraction_of_a_car_hidden_behind_another_in_front_and_behind():
    boxes = np.stack([_car(10.0, 0.0), _car(20.0, 0.0), _car(-10.0, 0.0), _car(-20.0, 1.5), _car(30.0, 0.0)])
    valid = np.array([True, True, True, True, False])
    occ = np.asarray(jax.jit(S.occluded_fraction)(jnp.asarray(boxes), jnp.asarray(valid)))
    assert occ[0] == 0.0 and occ[1] == 1.0 and occ[2] == 0.0 and occ[4] == 0.0
    assert 0.0 < occ[3] < 1.0  # partly behind the car at -10 m, across the +-pi bearing
    np.testing.assert_allclose(occ, _oracle(boxes, valid, S.NUM_RAYS))


def test_occluded_fraction_matches_the_ray_oracle_on_random_scenes():
    rng = np.random.default_rng(0)
    occluded = jax.jit(S.occluded_fraction, static_argnums=2)
    for _ in range(6):
        n = 12
        r, bearing = rng.uniform(5.0, 40.0, n), rng.uniform(-np.pi, np.pi, n)
        boxes = np.stack([_car(a * np.cos(b), a * np.sin(b), y) for a, b, y in zip(r, bearing, rng.uniform(-3, 3, n))])
        valid = rng.uniform(size=n) < 0.9
        got = np.asarray(occluded(jnp.asarray(boxes, jnp.float32), jnp.asarray(valid), 8))
        np.testing.assert_allclose(got, _oracle(boxes, valid, 8), atol=1e-6)


def test_apply_residuals_inverts_box_residuals():
    rng = np.random.default_rng(1)
    gt = np.stack([_car(*rng.uniform(-30, 30, 2), rng.uniform(-3, 3)) for _ in range(20)])
    residual = rng.normal(0.0, 0.3, (20, 7))
    box = np.asarray(S.apply_residuals(jnp.asarray(gt), jnp.asarray(residual)))
    np.testing.assert_allclose(metrics.box_residuals(gt, box), residual, atol=1e-5)


# ----------------------------------------------------------------------------- a known error law


def _p_detect(d):
    return 0.95 - 0.01 * d


def _bias(d):
    return np.stack([0.1 + 0.0 * d, -0.05 + 0.0 * d], -1)  # lon, lat


def _std(d):
    return np.stack([0.1 + 0.004 * d, 0.05 + 0.002 * d], -1)


def _scene(rng: np.random.Generator, n: int, near: float = 5.0, far: float = 65.0) -> np.ndarray:
    """``n`` cars in front of the sensor at random distances in [near, far), bearings
    and headings."""
    d, bearing = rng.uniform(near, far, n), rng.uniform(-0.5, 0.5, n)
    boxes = np.tile(_car(0.0, 0.0), (n, 1))
    boxes[:, 0], boxes[:, 1], boxes[:, 6] = d * np.cos(bearing), d * np.sin(bearing), rng.uniform(-3, 3, n)
    return boxes


def _synthetic_frame(rng: np.random.Generator) -> metrics.FrameMatches:
    """One frame of a detector with the error law above and ``Poisson(FP_RATE)``
    false positives."""
    gt = _scene(rng, 6)
    d = np.hypot(gt[:, 0], gt[:, 1])
    hit = np.flatnonzero(rng.uniform(size=len(gt)) < _p_detect(d))
    residual = np.zeros((len(hit), 7))
    residual[:, :2] = _bias(d[hit]) + _std(d[hit]) * rng.normal(size=(len(hit), 2))
    residual[:, 2:] = 0.05 * rng.normal(size=(len(hit), 5))
    c, s = np.cos(gt[hit, 6]), np.sin(gt[hit, 6])
    boxes = gt[hit] + residual
    boxes[:, 0] = gt[hit, 0] + c * residual[:, 0] - s * residual[:, 1]
    boxes[:, 1] = gt[hit, 1] + s * residual[:, 0] + c * residual[:, 1]
    total = np.full((len(hit), 7), 0.0025)
    total[:, :2] = _std(d[hit]) ** 2
    num_fp = rng.poisson(FP_RATE)
    boxes = np.concatenate([boxes, _scene(rng, num_fp)])
    total = np.concatenate([total, np.full((num_fp, 7), 0.5)])
    matched = np.concatenate([hit, np.full(num_fp, metrics.FrameMatches.NO_MATCH)])
    score = np.concatenate([0.9 - 0.005 * d[hit], np.full(num_fp, 0.2)])
    return metrics.FrameMatches(
        score=score,
        box=boxes,
        total=total,
        epistemic=None,
        aleatoric=None,
        roi=None,
        entropy=1.0 - score,
        mutual_info=0.5 * (1.0 - score),
        matched=np.tile(matched, (len(metrics.MATCH_SETTINGS), 1)),
        gt_boxes=gt,
        gt_difficulty=np.zeros(len(gt), int),
        gt_occlusion=np.zeros(len(gt)),
    )


@pytest.fixture(scope="module")
def fitted() -> S.Surrogate:
    rng = np.random.default_rng(2)
    return S.fit([_synthetic_frame(rng) for _ in range(500)], BEV_RANGE)


def test_fit_keeps_every_record_and_the_false_positive_rate(fitted):
    assert fitted.features.shape == (3000, 3) and fitted.residual.shape == (3000, 7)
    assert fitted.fp_box.shape[0] == 512  # ~750 false positives, subsampled
    assert float(fitted.fp_rate) == pytest.approx(FP_RATE, abs=0.15)
    np.testing.assert_allclose(fitted.residual[~fitted.detected], 0.0)


def test_capped_poisson_has_the_capped_poisson_law():
    u = np.random.default_rng(4).uniform(size=20000)
    counts = np.asarray(jax.jit(S.capped_poisson, static_argnums=2)(jnp.asarray(u), 1.5, 3))
    expected = stats.poisson(1.5).pmf(np.arange(4))
    expected[3] = stats.poisson(1.5).sf(2)
    np.testing.assert_allclose(np.bincount(counts, minlength=4) / len(counts), expected, atol=0.015)
    assert not np.asarray(S.capped_poisson(jnp.asarray(u), 0.0, 3)).any()


def test_perceive_jits_vmaps_and_reproduces_the_error_law_per_distance_bin(fitted):
    rng = np.random.default_rng(3)
    samples, num_fp = 200, 4
    gt = np.concatenate([_scene(rng, 60, 10.0, 60.0), [_car(-20.0, 0.0), _car(20.0, 30.0)]])
    valid = np.ones(len(gt), bool)
    valid[-1] = False  # the last one invalid, the one before it behind the sensor: never detected
    boxes, valid = np.broadcast_to(gt, (samples,) + gt.shape), np.broadcast_to(valid, (samples, len(gt)))
    run = jax.jit(jax.vmap(S.perceive, (0, None, 0, 0, None, None)), static_argnums=(4, 5))
    det = run(jax.random.split(jax.random.key(0), samples), fitted, jnp.asarray(boxes), jnp.asarray(valid), num_fp, 128)
    det = jax.tree.map(np.asarray, det)
    assert det.box.shape == det.total.shape == (samples, len(gt) + num_fp, 7)
    assert det.valid.shape == det.score.shape == det.mutual_info.shape == (samples, len(gt) + num_fp)
    assert not det.valid[:, len(gt) - 2 : len(gt)].any()
    d = np.hypot(gt[:, 0], gt[:, 1])
    residual = metrics.box_residuals(boxes, det.box[:, : len(gt)])
    for lo, hi in ((10.0, 25.0), (25.0, 40.0), (40.0, 60.0)):
        cars = np.flatnonzero((d >= lo) & (d < hi) & (gt[:, 0] > 0.0))
        hit = det.valid[:, cars]
        assert hit.mean() == pytest.approx(_p_detect(d[cars]).mean(), abs=0.06)
        r = residual[:, cars][hit][:, :2]  # [n, 2] lon, lat
        d_hit = np.broadcast_to(d[cars], hit.shape)[hit]
        z = (r - _bias(d_hit)) / _std(d_hit)  # standard normal under the law
        np.testing.assert_allclose(z.mean(0), 0.0, atol=0.2)  # a lon/lat or sign mix-up is off by > 1
        np.testing.assert_allclose(z.std(0), 1.0, atol=0.2)
    fp_count = det.valid[:, len(gt) :].sum(1)
    capped_mean = sum(stats.poisson(float(fitted.fp_rate)).sf(n) for n in range(num_fp))  # E min(N, num_fp)
    assert fp_count.mean() == pytest.approx(capped_mean, abs=0.3)  # 3.5 sigma of the mean of 200
    assert np.allclose(det.total[:, len(gt) :][det.valid[:, len(gt) :]], 0.5)  # drawn from the FP records


def test_save_load_round_trip_and_clear_errors(fitted, tmp_path):
    path = S.save(tmp_path / "s.npz", fitted)
    loaded = S.load(path)
    assert loaded.num_rays == fitted.num_rays
    for a, b in zip(jax.tree.leaves(fitted), jax.tree.leaves(loaded)):
        np.testing.assert_array_equal(a, b)
    assert [p.name for p in tmp_path.iterdir()] == ["s.npz"]  # no temporary file left
    with np.load(path) as data:
        np.savez(tmp_path / "bad.npz", **{k: data[k] for k in data.files if k != "fp_rate"})
    with pytest.raises(S.SurrogateError, match=r"bad\.npz: missing field 'fp_rate'"):
        S.load(tmp_path / "bad.npz")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(S.SurrogateError, match=r"text\.npz: unreadable \(.*\); not a surrogate file"):
        S.load(tmp_path / "text.npz")
