"""The HDL-64E with intensities and noise matched to real KITTI scans
(``LidarConfig.hdl64_kitti``; measured by ``python -m eval sensor``)."""

from jaxav.sim.lidar import LidarConfig


def get_config() -> LidarConfig:
    return LidarConfig.hdl64_kitti()
