"""PU-RRT with the path-level (joint) chance constraint: the risk summed over the path
from the root stays below 1 - p_safe (risk allocation by Boole), instead of each
waypoint's (Eq. 23)."""

from jaxav.planning.config import PlannerConfig


def get_config() -> PlannerConfig:
    return PlannerConfig(name="pu_rrt_path", chance_bound="path")
