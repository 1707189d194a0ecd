"""The simulated world: scenarios, traffic, ego dynamics and the LiDAR sensor.

Motion functions keep their module namespace (``dynamics.step``, ``traffic.step``).
"""

from jaxav.sim import dynamics, lidar, scenario, traffic
from jaxav.sim.dynamics import VehicleParams
from jaxav.sim.scenario import Clutter, Scenario, ScenarioConfig, sample
from jaxav.sim.traffic import TrafficConfig, Vehicles

__all__ = [
    "Clutter", "Road", "Scenario", "ScenarioConfig", "TrafficConfig", "VehicleParams", "Vehicles",
    "dynamics", "lidar", "sample", "scenario", "traffic",
]
