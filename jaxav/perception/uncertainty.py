"""Uncertainty of the Probabilistic PointRCNN from its T Monte Carlo dropout passes.

Every function takes the pass outputs stacked on a leading axis ``T`` and reduces it:

- boxes ``[T, ..., 7]`` (``[x, y, z, l, w, h, yaw]``, LiDAR frame),
- log-variances ``[T, ..., 7]`` of the aleatoric branch, in the same parameter order,
- class probabilities ``[T, ..., K]`` (``binary_probs`` turns a car probability
  ``[T, ...]`` into the two classes background / car).

Box variances ``[..., 7]`` follow one convention everywhere in jaxav: entries 0 and 1
are the centre variances along the box's own longitudinal (heading) and lateral axes,
the frame in which the stage-2 head regresses and predicts its log-variance (the
canonical RoI frame); entries 2-6 are the variances of z, l, w, h and yaw. With this
convention sigma_lon and sigma_lat of Eq. 13 are read off directly, and the epistemic
and aleatoric parts of Eq. 12 are expressed in the same frame before they are added.
Entropies use the natural logarithm (nats).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct
from jax.scipy.special import xlogy

from jaxav.geometry import rotation_2d, wrap_angle


def binary_probs(p_car: jax.Array) -> jax.Array:
    """Two-class probabilities ``[..., 2]`` (background, car) of car probabilities ``[...]``."""
    return jnp.stack([1.0 - p_car, p_car], -1)


def mean_box(boxes: jax.Array) -> jax.Array:
    """Eq. 2: the sample mean ``[..., 7]`` of the T box predictions ``[T, ..., 7]``; the
    yaw is averaged on the circle (``atan2`` of the mean sine and cosine)."""
    yaw = jnp.arctan2(jnp.mean(jnp.sin(boxes[..., 6]), 0), jnp.mean(jnp.cos(boxes[..., 6]), 0))
    return jnp.concatenate([jnp.mean(boxes[..., :6], 0), yaw[..., None]], -1)


@functools.partial(jax.jit, inline=True)
def epistemic_variance(boxes: jax.Array) -> jax.Array:
    """Eq. 3-4: the sample variance ``[..., 7]`` (``1/T`` normalisation) of the T box
    predictions ``[T, ..., 7]`` about their mean (Eq. 2).

    The centre deviations are rotated into the frame of the mean box (entries 0, 1 are
    the longitudinal and lateral variances, see the module docstring) and the yaw
    deviations are wrapped to [-pi, pi)."""
    mean = mean_box(boxes)  # [..., 7]
    rot = rotation_2d(-mean[..., 6])  # [..., 2, 2]
    d_xy = jnp.einsum("...ij,t...j->t...i", rot, boxes[..., :2] - mean[..., :2])  # [T, ..., 2]
    d_rest = boxes[..., 2:6] - mean[..., 2:6]  # [T, ..., 4]
    d_yaw = wrap_angle(boxes[..., 6:7] - mean[..., 6:7])  # [T, ..., 1]
    return jnp.mean(jnp.concatenate([d_xy, d_rest, d_yaw], -1) ** 2, 0)


def aleatoric_variance(log_var: jax.Array) -> jax.Array:
    """Aleatoric variance ``[..., 7]``: the mean over passes of ``exp(log_var)``, the
    log-variances ``[T, ..., 7]`` predicted by the aleatoric layers (Fig. 2, Eq. 11)."""
    return jnp.mean(jnp.exp(log_var), 0)


def mean_probability(probs: jax.Array) -> jax.Array:
    """The MC-dropout class probability ``[..., K]``: the mean of ``probs [T, ..., K]``."""
    return jnp.mean(probs, 0)


def predictive_entropy(probs: jax.Array) -> jax.Array:
    """Eq. 8: ``PE = -sum_k pbar_k log pbar_k`` ``[...]`` of the mean probability of the T
    passes ``probs [T, ..., K]``; 0 log 0 = 0, at most ``log K``."""
    p_mean = mean_probability(probs)
    return -jnp.sum(xlogy(p_mean, p_mean), -1)


@functools.partial(jax.jit, inline=True)
def mutual_information(probs: jax.Array) -> jax.Array:
    """Eq. 9: ``MI = PE + 1/T sum_t sum_k p_tk log p_tk`` ``[...]``: the predictive
    entropy minus the mean entropy of the single passes; zero when all passes agree and
    never above PE (clamped at 0 against rounding)."""
    mean_pass_entropy = -jnp.mean(jnp.sum(xlogy(probs, probs), -1), 0)
    return jnp.maximum(predictive_entropy(probs) - mean_pass_entropy, 0.0)


@struct.dataclass
class BoxUncertainty:
    """Per-detection summary of T MC-dropout passes (Eq. 2-4, 8, 9, 12)."""

    box: jax.Array  # [..., 7] mean box (Eq. 2)
    epistemic: jax.Array  # [..., 7] epistemic variance (Eq. 3-4), box-frame centre
    aleatoric: jax.Array  # [..., 7] mean of exp(log_var), box-frame centre
    total: jax.Array  # [..., 7] epistemic + aleatoric (Eq. 12)
    prob: jax.Array  # [..., K] mean class probability
    entropy: jax.Array  # [...] predictive entropy (Eq. 8), nats
    mutual_info: jax.Array  # [...] mutual information (Eq. 9), nats


def summarize(boxes: jax.Array, log_var: jax.Array, probs: jax.Array) -> BoxUncertainty:
    """All per-detection uncertainties of T passes: boxes and log-variances
    ``[T, ..., 7]``, class probabilities ``[T, ..., K]``."""
    epistemic, aleatoric = epistemic_variance(boxes), aleatoric_variance(log_var)
    return BoxUncertainty(
        box=mean_box(boxes),
        epistemic=epistemic,
        aleatoric=aleatoric,
        total=epistemic + aleatoric,
        prob=mean_probability(probs),
        entropy=predictive_entropy(probs),
        mutual_info=mutual_information(probs),
    )


@struct.dataclass
class SpatialUncertainty:
    """The planner's view of one uncertain box (Eq. 13-15), world frame when an ego pose
    is given, else the LiDAR frame. Subscript a is the box's longitudinal axis (along
    its heading, half-length l/2), b its lateral axis (half-width w/2)."""

    center: jax.Array  # [..., 2] mean centre (x, y)
    yaw: jax.Array  # [...] mean heading
    sigma_lon: jax.Array  # [...] centre std along the heading (Eq. 13)
    sigma_lat: jax.Array  # [...] centre std across the heading (Eq. 13)
    delta_a: jax.Array  # [...] std of the boundary along the heading from l and yaw (Eq. 14)
    delta_b: jax.Array  # [...] std of the boundary across the heading from w and yaw (Eq. 14)
    l_a: jax.Array  # [...] half-length grown by k delta_a (Eq. 15)
    l_b: jax.Array  # [...] half-width grown by k delta_b (Eq. 15)
    cov: jax.Array  # [..., 2, 2] position covariance incl. extent terms (Eq. 15)


@functools.partial(jax.jit, static_argnames="k", inline=True)
def spatial_uncertainty(
    box_mean: jax.Array, box_var: jax.Array, ego_pose: jax.Array | None = None, k: float = 0.0
) -> SpatialUncertainty:
    """Eq. 13-15: the spatial uncertainty of boxes ``[..., 7]`` with variances
    ``[..., 7]`` (box-frame centre, see the module docstring; usually Eq. 12's total).

    - Eq. 13: ``sigma_lon = sqrt(var[0])``, ``sigma_lat = sqrt(var[1])``.
    - Eq. 14: a heading error ``d yaw`` moves a corner ``(+-l/2, +-w/2)`` by
      ``d yaw (-+w/2, +-l/2)`` (first order), and a size error ``d l`` moves the front
      and rear faces by ``d l / 2``. So the boundary's position std along each axis is
      ``Delta_a = sqrt(var_l / 4 + (w/2)^2 var_yaw)`` and
      ``Delta_b = sqrt(var_w / 4 + (l/2)^2 var_yaw)``.
    - Eq. 15: ``L_a = l/2 + k Delta_a`` and ``L_b = w/2 + k Delta_b`` are the half
      extents of the ``k``-sigma envelope of the boundary (``k = 0``: the nominal half
      extents, the support the planner adds to its offsets); the position covariance is
      ``cov = R(yaw) diag(sigma_lon^2 + Delta_a^2, sigma_lat^2 + Delta_b^2) R(yaw)^T``,
      so that ``u^T cov u`` is the variance of each corner's coordinate along either
      box axis ``u``.

    ``ego_pose [3]`` (x, y, yaw of the LiDAR in the world) moves centre, heading and
    covariance from the LiDAR frame into the world frame."""
    half_l, half_w = 0.5 * box_mean[..., 3], 0.5 * box_mean[..., 4]
    sigma_lon, sigma_lat = jnp.sqrt(box_var[..., 0]), jnp.sqrt(box_var[..., 1])
    delta_a = jnp.sqrt(0.25 * box_var[..., 3] + half_w**2 * box_var[..., 6])
    delta_b = jnp.sqrt(0.25 * box_var[..., 4] + half_l**2 * box_var[..., 6])
    center, yaw = box_mean[..., :2], box_mean[..., 6]
    if ego_pose is not None:
        center = center @ rotation_2d(ego_pose[2]).T + ego_pose[:2]
        yaw = wrap_angle(yaw + ego_pose[2])
    rot = rotation_2d(yaw)  # [..., 2, 2]
    var_box = jnp.stack([sigma_lon**2 + delta_a**2, sigma_lat**2 + delta_b**2], -1)  # [..., 2]
    cov = jnp.einsum("...ik,...k,...jk->...ij", rot, var_box, rot)
    return SpatialUncertainty(
        center=center,
        yaw=yaw,
        sigma_lon=sigma_lon,
        sigma_lat=sigma_lat,
        delta_a=delta_a,
        delta_b=delta_b,
        l_a=half_l + k * delta_a,
        l_b=half_w + k * delta_b,
        cov=cov,
    )
