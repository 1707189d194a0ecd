"""Building planning problems and checking them on the host.

``problem_with_beliefs`` is the problem of a simulated scene with given obstacle
beliefs (the closed loop's, from perception); ``problem_from_scenario`` takes the true
boxes with a given uncertainty as the beliefs (tests, benchmarks).
``validate_problem`` names the field and value of a bad input (the jitted planner only
returns ``PlanResult.INVALID_INPUT``).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxav.datatypes import ObstacleBelief, belief_from_boxes
from jaxav.planning.config import PlannerConfig
from jaxav.planning.types import Problem
from jaxav.sim.scenario import Scenario


class ProblemError(ValueError):
    """A planning problem the planner cannot accept."""


def problem_with_beliefs(scenario: Scenario, cfg: PlannerConfig, obstacles: ObstacleBelief) -> Problem:
    """The problem of one (unbatched) scene with the given obstacle beliefs: the true ego
    state with the planner's localisation covariance ``cfg.initial_cov``, the goal with
    ``cfg.goal_radius``, the chance bound ``1 - cfg.p_safe``, and the road (each cycle
    of the closed loop)."""
    return Problem(
        ego_state=scenario.ego_state,
        ego_cov=jnp.asarray(cfg.initial_cov, jnp.float32),
        ego_half_extent=0.5 * scenario.ego_size[:2],
        goal=scenario.goal[:2],
        goal_radius=jnp.asarray(cfg.goal_radius, jnp.float32),
        risk_bound=jnp.asarray(1.0 - cfg.p_safe, jnp.float32),
        road=scenario.road,
        obstacles=obstacles,
    )


def problem_from_scenario(
    scenario: Scenario, cfg: PlannerConfig, capacity: int | None = None,
    position_std: jnp.ndarray | float = 0.3, extent_std: jnp.ndarray | float = 0.1,
) -> Problem:
    """``problem_with_beliefs`` with the traffic as the beliefs (``belief_from_boxes``,
    ``capacity`` slots, by default one per vehicle slot; fewer slots are cheaper to plan
    with, and keep the vehicles nearest to the ego). Roadside clutter lies off the road,
    which the road bounds already exclude."""
    v = scenario.vehicles
    capacity = v.valid.shape[0] if capacity is None else capacity
    beliefs = belief_from_boxes(v.boxes, v.speed, v.valid, capacity, position_std, extent_std,
                                nearest_to=scenario.ego_state[:2])
    return problem_with_beliefs(scenario, cfg, beliefs)


def _check_finite(name: str, value: np.ndarray, mask: np.ndarray | None = None) -> None:
    bad = ~np.isfinite(value)
    if mask is not None:
        bad &= mask.reshape(mask.shape + (1,) * (bad.ndim - mask.ndim))
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ProblemError(f"{name}{list(index)} = {value[index]} is not finite")


def validate_problem(problem: Problem) -> None:
    """Raises ``ProblemError`` naming the first bad field and value of one unbatched
    problem: a non-finite value (obstacles: valid slots only), a non-positive goal radius
    or size, a covariance that is not symmetric positive semi-definite, or a start or
    goal outside the road."""
    p = {name: np.asarray(getattr(problem, name)) for name in ("ego_state", "ego_cov", "ego_half_extent", "goal",
                                                               "goal_radius", "risk_bound")}
    road = {name: np.asarray(getattr(problem.road, name)) for name in ("lane_width", "num_lanes", "x_min", "x_max")}
    obs = problem.obstacles
    valid = np.asarray(obs.valid)
    for name, value in p.items():
        _check_finite(name, value)
    for name, value in road.items():
        _check_finite(f"road.{name}", value.astype(float))
    for name in ("centre", "half_extent", "yaw", "velocity", "position_cov", "extent_std", "existence", "entropy",
                 "mutual_info"):
        _check_finite(f"obstacles.{name}", np.asarray(getattr(obs, name)), valid)
    if not 0.0 < p["risk_bound"] < 1.0:
        raise ProblemError(f"risk_bound = {p['risk_bound']} must lie in (0, 1) (it is 1 - p_safe)")
    if p["goal_radius"] <= 0:
        raise ProblemError(f"goal_radius = {p['goal_radius']} must be positive")
    if np.any(p["ego_half_extent"] <= 0):
        raise ProblemError(f"ego_half_extent = {p['ego_half_extent']} must be positive")
    half = np.asarray(obs.half_extent)[valid]
    if np.any(half <= 0):
        raise ProblemError(f"obstacles.half_extent = {half[np.any(half <= 0, -1)][0]} must be positive")
    covs = [("ego_cov", p["ego_cov"])] + [(f"obstacles.position_cov[{i}]", c)
                                           for i, c in zip(np.flatnonzero(valid), np.asarray(obs.position_cov)[valid])]
    for name, cov in covs:
        if not np.allclose(cov, cov.T, atol=1e-6) or np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() < -1e-6:
            raise ProblemError(f"{name} = {cov.tolist()} is not symmetric positive semi-definite")
    width = float(road["lane_width"] * road["num_lanes"])
    for name, (x, y) in (("ego_state", p["ego_state"][:2]), ("goal", p["goal"])):
        if not (road["x_min"] <= x <= road["x_max"] and 0.0 <= y <= width):
            raise ProblemError(f"{name} position ({x:.3f}, {y:.3f}) lies outside the road "
                               f"x in [{float(road['x_min'])}, {float(road['x_max'])}], y in [0, {width}]")
