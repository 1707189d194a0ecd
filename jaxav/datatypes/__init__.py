"""The types several layers share, at the bottom of the stack (as waymax's
``datatypes``): the road, the drivable area, the lanes, the obstacle beliefs perception
hands to the planner, the matrix aliases of configurations and the label conventions.
Imports only ``jaxav.geometry`` and ``jaxav.config`` below it."""

from jaxav.datatypes.area import AreaError, DrivableArea, swept_box
from jaxav.datatypes.belief import ObstacleBelief, belief_from_boxes, pack_nearest
from jaxav.datatypes.lanes import LaneError, Lanes, lane_direction
from jaxav.datatypes.labels import OCCLUSION_THRESHOLDS, occlusion_level
from jaxav.datatypes.matrices import Matrix2, Matrix3
from jaxav.datatypes.road import Road

__all__ = ["AreaError", "DrivableArea", "LaneError", "Lanes", "Matrix2", "Matrix3", "OCCLUSION_THRESHOLDS",
           "ObstacleBelief", "Road", "belief_from_boxes", "lane_direction", "occlusion_level", "pack_nearest",
           "swept_box"]
