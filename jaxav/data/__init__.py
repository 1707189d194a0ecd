"""LiDAR data: the KITTI object format (``kitti``), simulated datasets in that layout
(``generate``, ``python -m jaxav.data``) and the detector's batch pipeline
(``dataset``)."""

from jaxav.data import dataset, kitti
from jaxav.data.dataset import Batch, DataConfig, make_source
from jaxav.data.kitti import KittiFormatError, KittiFrame, load_frame

__all__ = ["Batch", "DataConfig", "KittiFormatError", "KittiFrame", "dataset", "kitti", "load_frame", "make_source"]
