"""PU-RRT whose stop check also holds a vehicle ahead in the ego's lane to braking at
6 m/s^2 from each node's time on (``leader_decel``; the default keeps its velocity):
the gap a follower must keep, as RSS's safe longitudinal distance without the
response time."""

from jaxav.planning.config import PlannerConfig


def get_config() -> PlannerConfig:
    return PlannerConfig(name="pu_rrt_leader", leader_decel=6.0)
