"""Chance-constrained closed-loop RRT: PU-RRT, with CC-RRT and CL-RRT as configurations.

``make_planner(cfg)(key, problem) -> PlanResult`` plans once (Alg. 1 and 3); jit it and
vmap it, or use ``make_batch_planner(cfg, group_size)(keys, problems)`` for batches;
``make_replanner(cfg)(key, problem, previous_path) -> PlanResult`` is one cycle of the
execution loop (Alg. 2). Problems hold arrays only (``Problem``, ``ObstacleBelief``);
``problem_from_scenario`` builds one from a simulated scene and ``validate_problem``
checks one on the host. Figures: ``jaxav.planning.plot`` (imports matplotlib).
"""

from jaxav.planning import risk, stopping
from jaxav.planning.config import PlannerConfig
from jaxav.planning.problem import (
    ProblemError, belief_from_boxes, pack_nearest, problem_from_scenario, validate_problem,
)
from jaxav.planning.pu_rrt import make_batch_planner, make_planner, make_replanner
from jaxav.planning.tree import Tree
from jaxav.planning.types import ObstacleBelief, Path, PlanResult, PlanStats, Problem

__all__ = [
    "ObstacleBelief", "Path", "PlanResult", "PlanStats", "PlannerConfig", "Problem", "ProblemError", "Tree",
    "belief_from_boxes", "make_batch_planner", "make_planner", "make_replanner", "pack_nearest", "problem_from_scenario",
    "risk", "stopping", "validate_problem",
]
