"""A per-obstacle error model of the detector (the perception surrogate of the closed loop).

The closed-loop sweep runs too many episodes for the neural detector on a CPU, so
``perceive`` replaces "LiDAR scan + detector" by sampling, for every ground-truth
vehicle, what the detector would have reported. The model is a k-nearest-neighbour
conditional bootstrap fitted (``fit``) to the detector's measured behaviour on
held-out frames:

- ground-truth records: per held-out vehicle its ``features`` (BEV distance, folded
  observation angle, ``occluded_fraction``), whether a detection matched it under
  ``metrics.UNCERTAINTY_SETTING`` (BEV IoU > 0.5) and, when one did, that detection's
  residual w.r.t. the vehicle (``metrics.box_residuals(gt, detection)``: the centre
  error along and across the vehicle's own axes, then z, l, w, h, yaw), total
  variance (Eq. 12), score, entropy (Eq. 8) and mutual information (Eq. 9);
- false-positive records: the unmatched detections as they were (LiDAR frame), and
  the mean number of them per frame.

``perceive`` looks up the ``k`` records nearest to each vehicle's features (distance
in units of ``Surrogate.feature_scale``), detects it with the fraction of those that
were detected, and if so reports a detected neighbour's residual applied to the
vehicle (``apply_residuals``) with that neighbour's variance, score, entropy and
mutual information; then adds ``Poisson(fp_rate)`` false-positive records. Vehicles
outside the detector's BEV crop (``bev_range``) are never detected. The occlusion
feature is geometric (``occluded_fraction`` of the vehicle boxes alone, the same
function at fit and at sampling time), not the scan's ray count, so the surrogate
needs no scan.

Fitting is host NumPy; ``perceive`` is fixed-shape JAX (jit and vmap it). ``save`` /
``load`` keep a fitted model in one ``.npz`` file.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.scipy.special import gammaln, xlogy

from jaxav import files, geometry
from jaxav.perception import metrics

FORMAT = 1
FILE_NAME = "surrogate.npz"  # the surrogate of a model, beside it in the model directory
FEATURES = ("distance", "observation_angle", "occluded_fraction")
FEATURE_SCALE = (10.0, 0.5, 0.25)  # m, rad, fraction: one unit of each counts the same in the kNN distance
NUM_RAYS = 16  # bearings per box of occluded_fraction


class SurrogateError(ValueError):
    """A surrogate file that is missing a field or is not a surrogate file."""


# ----------------------------------------------------------------------------- features


def occluded_fraction(boxes: jax.Array, valid: jax.Array, num_rays: int = NUM_RAYS) -> jax.Array:
    """Geometric bird's-eye-view occlusion ``[V]`` of boxes ``[V, 7]`` (valid ``[V]``)
    seen from the origin of their frame (the sensor): ``num_rays`` bearings spread
    evenly over the angular interval each box's BEV corners subtend (cell centres), and
    the fraction of them that a valid box with a nearer centre also subtends. Angles are
    taken relative to each box's centre bearing, so intervals across the +-pi bearing
    are handled; a box must not contain the origin. 0 for invalid boxes."""
    bearing = jnp.arctan2(boxes[:, 1], boxes[:, 0])  # [V]
    corners = geometry.box_corners_bev(boxes)  # [V, 4, 2]
    rel = geometry.wrap_angle(jnp.arctan2(corners[..., 1], corners[..., 0]) - bearing[:, None])  # [V, 4]
    lo, hi = rel.min(-1), rel.max(-1)  # [V]
    t = (jnp.arange(num_rays) + 0.5) / num_rays  # [R]
    rays = bearing[:, None] + lo[:, None] + t * (hi - lo)[:, None]  # [V, R]
    in_other = geometry.wrap_angle(rays[:, :, None] - bearing)  # [V, R, V]: ray of box i relative to box j
    covered = (in_other >= lo) & (in_other <= hi)
    distance = jnp.hypot(boxes[:, 0], boxes[:, 1])
    nearer = valid[None, :] & (distance[None, :] < distance[:, None])  # [V, V]: j is nearer than i
    occluded = jnp.any(covered & nearer[:, None, :], -1)  # [V, R]
    return jnp.where(valid, occluded.mean(-1), 0.0)


def features(boxes: jax.Array, valid: jax.Array, num_rays: int = NUM_RAYS) -> jax.Array:
    """The surrogate's features ``[V, 3]`` of boxes ``[V, 7]`` (LiDAR frame, valid
    ``[V]``), ``FEATURES``: the BEV distance of the centre, the observation angle (heading
    minus bearing) folded into [0, pi/2] (0: seen end-on, pi/2: seen side-on) and
    ``occluded_fraction``."""
    bearing = jnp.arctan2(boxes[:, 1], boxes[:, 0])
    alpha = jnp.abs(geometry.wrap_angle(boxes[:, 6] - bearing))
    folded = jnp.minimum(alpha, jnp.pi - alpha)
    distance = jnp.hypot(boxes[:, 0], boxes[:, 1])
    return jnp.stack([distance, folded, occluded_fraction(boxes, valid, num_rays)], -1)


def apply_residuals(gt: jax.Array, residual: jax.Array) -> jax.Array:
    """The boxes ``[..., 7]`` whose ``metrics.box_residuals(gt, box)`` is ``residual``
    ``[..., 7]`` (up to the modulo-pi fold of the heading): the centre error rotated from
    the axes of ``gt [..., 7]`` into its frame and added, sizes, z and heading added."""
    xy = gt[..., :2] + jnp.einsum("...ij,...j->...i", geometry.rotation_2d(gt[..., 6]), residual[..., :2])
    yaw = geometry.wrap_angle(gt[..., 6] + residual[..., 6])
    return jnp.concatenate([xy, gt[..., 2:6] + residual[..., 2:6], yaw[..., None]], -1)


# ----------------------------------------------------------------------------- the model


@struct.dataclass
class Surrogate:
    """A fitted surrogate: ``N`` ground-truth records and ``M`` false-positive records
    (see the module docstring). Variances follow the box-frame convention of
    ``uncertainty.py``."""

    features: jax.Array  # [N, 3] FEATURES of each held-out vehicle
    detected: jax.Array  # [N] bool, a detection matched it
    residual: jax.Array  # [N, 7] box_residuals(gt, detection); 0 where not detected
    total: jax.Array  # [N, 7] the detection's total variance (Eq. 12); 1 where not detected
    score: jax.Array  # [N] the detection's score; 0 where not detected
    entropy: jax.Array  # [N] its predictive entropy (Eq. 8)
    mutual_info: jax.Array  # [N] its mutual information (Eq. 9)
    fp_box: jax.Array  # [M, 7] false positives, LiDAR frame
    fp_total: jax.Array  # [M, 7] their total variance
    fp_score: jax.Array  # [M]
    fp_entropy: jax.Array  # [M]
    fp_mutual_info: jax.Array  # [M]
    fp_rate: jax.Array  # [] mean false positives per frame
    feature_scale: jax.Array  # [3] units of the kNN feature distance (FEATURE_SCALE)
    bev_range: jax.Array  # [4] (x_min, y_min, x_max, y_max) m, the detector's crop; outside it nothing is detected
    num_rays: int = struct.field(pytree_node=False, default=NUM_RAYS)  # bearings of occluded_fraction


def stack_vehicles(
    matches: Sequence[metrics.FrameMatches], hidden: Sequence[np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Every frame's vehicles on one fixed capacity ``V`` (the largest frame): boxes
    ``[F, V, 7]`` and valid ``[F, V]``, each frame's ground truth (``gt_boxes``, in its
    order) first, then its ``hidden [U, 7]`` vehicles (those without a LiDAR return, which
    the detector's ground truth leaves out) when given."""
    hidden = hidden if hidden is not None else [np.zeros((0, 7))] * len(matches)
    if len(hidden) != len(matches):
        raise ValueError(f"hidden: {len(hidden)} frames, matches: {len(matches)}")
    frames = [np.concatenate([m.gt_boxes, np.reshape(h, (-1, 7))]) for m, h in zip(matches, hidden)]
    capacity = max([len(b) for b in frames] + [1])
    boxes = np.zeros((len(frames), capacity, 7))
    valid = np.zeros((len(frames), capacity), bool)
    for i, b in enumerate(frames):
        boxes[i, : len(b)], valid[i, : len(b)] = b, True
    return boxes, valid


def _f32(x) -> jax.Array:
    return jnp.asarray(x, jnp.float32)


def _subsample(rng: np.random.Generator, n: int, cap: int) -> np.ndarray:
    """Indices of at most ``cap`` of ``n`` records, drawn without replacement, in order."""
    return np.arange(n) if n <= cap else np.sort(rng.choice(n, cap, replace=False))


_RECORD_FIELDS = ("box", "total", "score", "entropy", "mutual_info")  # FrameMatches fields a record keeps


def _vehicle_records(m: metrics.FrameMatches, vehicles: np.ndarray, setting: int) -> dict[str, np.ndarray]:
    """Per vehicle of one frame (``vehicles [V, 7]``: its ground truth, then hidden
    ones): ``detected [V]``, a detection matched it under ``MATCH_SETTINGS[setting]``,
    and that detection's ``residual`` (``box_residuals(vehicle, detection)``), total
    variance, score, entropy and mutual information; 0 (variance 1) where none did."""
    detection = np.full(len(vehicles), metrics.FrameMatches.NO_MATCH)
    hit = np.flatnonzero(m.matched[setting] != metrics.FrameMatches.NO_MATCH)
    detection[m.matched[setting][hit]] = hit
    found = detection != metrics.FrameMatches.NO_MATCH
    out = {"detected": found, "residual": np.zeros((len(vehicles), 7)), "total": np.ones((len(vehicles), 7))}
    out |= {name: np.zeros(len(vehicles)) for name in ("score", "entropy", "mutual_info")}
    out["residual"][found] = metrics.box_residuals(vehicles[found], m.box[detection[found]])
    for name in ("total", "score", "entropy", "mutual_info"):
        out[name][found] = getattr(m, name)[detection[found]]
    return out


def fit(
    matches: Sequence[metrics.FrameMatches],
    bev_range: Sequence[float],
    hidden: Sequence[np.ndarray] | None = None,
    feature_scale: Sequence[float] = FEATURE_SCALE,
    num_rays: int = NUM_RAYS,
    max_records: int = 4096,
    max_false_positives: int = 512,
    seed: int = 0,
) -> Surrogate:
    """The surrogate of the detector whose held-out frames are ``matches`` (``[F]``, one
    ``FrameMatches`` per frame). ``hidden`` gives per frame the boxes ``[U, 7]`` of the
    vehicles the detector's ground truth left out for having no LiDAR return: they
    are undetected records and occluders. Occlusion is ``occluded_fraction`` of each
    frame's vehicles (ground truth and hidden). ``bev_range`` is the detector's
    (x_min, y_min, x_max, y_max) crop. At most ``max_records`` ground-truth and
    ``max_false_positives`` false-positive records are kept, subsampled uniformly with
    ``seed``. Raises ``ValueError`` when the frames hold no vehicle."""
    s = metrics.MATCH_SETTINGS.index(metrics.UNCERTAINTY_SETTING)
    boxes, valid = stack_vehicles(matches, hidden)
    feats = np.asarray(jax.jit(jax.vmap(lambda b, v: features(b, v, num_rays)))(boxes, valid))  # [F, V, 3]
    rows = [_vehicle_records(m, boxes[f, valid[f]], s) for f, m in enumerate(matches)]
    rows = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    false = [m.matched[s] == metrics.FrameMatches.NO_MATCH for m in matches]
    fp = {k: np.concatenate([getattr(m, k)[f] for m, f in zip(matches, false)]) for k in _RECORD_FIELDS}
    feats = feats[valid]
    if len(feats) == 0:
        raise ValueError(f"no vehicle in the {len(matches)} frames: nothing to fit")
    rng = np.random.default_rng(seed)
    keep = _subsample(rng, len(feats), max_records)
    rows = {k: v[keep] for k, v in rows.items()}
    num_fp = len(fp["score"])
    if num_fp == 0:  # one inert record keeps the shapes; fp_rate 0 never draws it
        fp = {k: np.zeros((1,) + v.shape[1:]) for k, v in fp.items()} | {"total": np.ones((1, 7))}
    else:
        fp = {k: v[_subsample(rng, num_fp, max_false_positives)] for k, v in fp.items()}
    return Surrogate(
        features=_f32(feats[keep]),
        detected=jnp.asarray(rows["detected"]),
        residual=_f32(rows["residual"]),
        total=_f32(rows["total"]),
        score=_f32(rows["score"]),
        entropy=_f32(rows["entropy"]),
        mutual_info=_f32(rows["mutual_info"]),
        fp_box=_f32(fp["box"]),
        fp_total=_f32(fp["total"]),
        fp_score=_f32(fp["score"]),
        fp_entropy=_f32(fp["entropy"]),
        fp_mutual_info=_f32(fp["mutual_info"]),
        fp_rate=_f32(num_fp / len(matches)),
        feature_scale=_f32(feature_scale),
        bev_range=_f32(bev_range),
        num_rays=num_rays,
    )


# ----------------------------------------------------------------------------- sampling


def capped_poisson(u: jax.Array, rate: jax.Array, cap: int) -> jax.Array:
    """``min(N, cap)`` for ``N ~ Poisson(rate)`` by inversion of its CDF at the uniform
    ``u [...]``: the number (int ``[...]``) of ``n < cap`` with ``P(N <= n) < u``."""
    n = jnp.arange(cap)
    cdf = jnp.cumsum(jnp.exp(xlogy(n, rate) - rate - gammaln(n + 1.0)))  # [cap]
    return jnp.sum(u[..., None] > cdf, -1)


def perceive(
    key: jax.Array, surrogate: Surrogate, boxes: jax.Array, valid: jax.Array, num_false_positives: int, k: int = 32
) -> metrics.FrameDetections:
    """What the detector would report for the vehicles ``boxes [V, 7]`` (LiDAR frame,
    valid ``[V]``) of one frame: detections with ``V + num_false_positives`` slots, slot
    ``i < V`` the detection of vehicle ``i`` (valid when it is detected), the last
    ``num_false_positives`` (static) the false positives (see the module docstring;
    their Poisson count is capped at the capacity). ``k`` (static) nearest records decide
    each vehicle. All draws are one uniform array inverted by hand (discrete draws
    compile slowly under vmap). Fixed shapes: jit and vmap it."""
    v, m, f = boxes.shape[0], surrogate.fp_score.shape[0], num_false_positives
    k = min(k, surrogate.detected.shape[0])
    u_detect, u_pick, u_count, u_fp = jnp.split(jax.random.uniform(key, (2 * v + 1 + f,)), [v, 2 * v, 2 * v + 1])
    feats = features(boxes, valid, surrogate.num_rays) / surrogate.feature_scale  # [V, 3]
    records = surrogate.features / surrogate.feature_scale  # [N, 3]
    gap2 = jnp.sum(feats**2, -1)[:, None] - 2.0 * feats @ records.T + jnp.sum(records**2, -1)  # [V, N]
    _, neighbours = jax.lax.top_k(-gap2, k)  # [V, k]
    found = surrogate.detected[neighbours]  # [V, k]
    lo, hi = surrogate.bev_range[:2], surrogate.bev_range[2:]
    visible = valid & jnp.all((boxes[:, :2] >= lo) & (boxes[:, :2] <= hi), -1)
    detected = visible & (u_detect < jnp.mean(found, -1))
    nth = jnp.floor(u_pick * jnp.sum(found, -1))  # [V] a detected neighbour, uniformly
    pick = jnp.argmax(jnp.cumsum(found, -1) > nth[:, None], -1)
    record = jnp.take_along_axis(neighbours, pick[:, None], 1)[:, 0]  # [V]
    count = capped_poisson(u_count[0], surrogate.fp_rate, f)
    fp = jnp.minimum(jnp.floor(u_fp * m).astype(jnp.int32), m - 1)  # [F]
    return metrics.FrameDetections(
        box=jnp.concatenate([apply_residuals(boxes, surrogate.residual[record]), surrogate.fp_box[fp]]),
        score=jnp.concatenate([surrogate.score[record], surrogate.fp_score[fp]]),
        total=jnp.concatenate([surrogate.total[record], surrogate.fp_total[fp]]),
        entropy=jnp.concatenate([surrogate.entropy[record], surrogate.fp_entropy[fp]]),
        mutual_info=jnp.concatenate([surrogate.mutual_info[record], surrogate.fp_mutual_info[fp]]),
        valid=jnp.concatenate([detected, jnp.arange(f) < count]),
    )


# ----------------------------------------------------------------------------- files

_ARRAYS = tuple(name for name in Surrogate.__dataclass_fields__ if name != "num_rays")


def save(path: str | os.PathLike, surrogate: Surrogate) -> pathlib.Path:
    """Writes ``surrogate`` to the ``.npz`` file ``path`` atomically
    (``jaxav.files.atomic_write``) and returns the path."""
    arrays = {name: np.asarray(getattr(surrogate, name)) for name in _ARRAYS}
    return files.atomic_write_npz(path, format=FORMAT, num_rays=surrogate.num_rays, **arrays)


def load(path: str | os.PathLike) -> Surrogate:
    """The surrogate ``save`` wrote to ``path``. Raises ``SurrogateError`` naming the
    file for a file that is missing or not an ``.npz``, and the field for a missing
    field or another format version."""
    try:
        stored = files.load_npz(path)
    except files.UnreadableFileError as e:
        raise SurrogateError(f"{e}; not a surrogate file") from None
    for name in ("format", "num_rays") + _ARRAYS:
        if name not in stored:
            raise SurrogateError(f"{path}: missing field {name!r}")
    if int(stored["format"]) != FORMAT:
        raise SurrogateError(f"{path}: format {int(stored['format'])}, expected {FORMAT}")
    arrays = {name: jnp.asarray(stored[name]) for name in _ARRAYS}
    return Surrogate(**arrays, num_rays=int(stored["num_rays"]))
