"""Label conventions shared by the simulated dataset and the detection metrics."""

from __future__ import annotations

import numpy as np

OCCLUSION_THRESHOLDS = (0.3, 0.7)  # occluded fraction -> KITTI occlusion levels 0 / 1 / 2


def occlusion_level(occluded_fraction: np.ndarray) -> np.ndarray:
    """KITTI's occlusion level (0 fully visible, 1 partly, 2 largely occluded) of each
    occluded fraction in ``[0, 1]``, cut at ``OCCLUSION_THRESHOLDS``."""
    return np.digitize(np.asarray(occluded_fraction), OCCLUSION_THRESHOLDS).astype(np.int32)
