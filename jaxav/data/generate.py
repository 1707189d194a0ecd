"""Simulated datasets in the KITTI object format.

``generate(DIR, N, seed, config)`` (the command line: ``python -m jaxav.data``) writes
``DIR/training/{velodyne,label_2,calib}/000000.*`` and then the split files
``DIR/ImageSets/train.txt`` / ``val.txt`` (frame ``i`` is in val when ``i % 5 == 4``).

Frame ``i`` is simulated from ``frame_key(seed, i) = fold_in(key(seed), i)``, split into
a scenario key and a scan key, so a frame does not depend on ``N`` or on the order in
which frames are written. Each file is written atomically and the label file last; a
frame counts as finished when all three files exist, so rerunning after a kill
completes the missing frames and leaves the finished ones untouched. The seed and
configuration are recorded in ``DIR/generate.json``; resuming with other ones fails.

Labels: every valid vehicle with at least one LiDAR point is a ``Car``, with
- ``occluded`` 0 / 1 / 2 for an occluded fraction below 0.3 / below 0.7 / above;
- ``bbox2d`` the bounding rectangle in image 2 (``P2``, 1242 x 375 pixels) of the box
  clipped to the camera's near plane, then to the image;
- ``truncated`` = 1 - (area of that rectangle inside the image) / (its whole area);
- boxes that project nowhere into the image (e.g. behind the camera) get
  ``bbox2d = -1 -1 -1 -1`` and ``truncated = 1``; they are kept, since the simulated
  LiDAR sees all around;
- ``alpha`` = ``rotation_y - atan2(x, z)`` of the camera-frame location, wrapped.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib

import jax
import numpy as np
from tqdm import tqdm

from jaxav import config as config_lib
from jaxav import files, geometry
from jaxav.data import kitti
from jaxav.datatypes import occlusion_level
from jaxav.sim import lidar
from jaxav.sim import scenario as scenario_lib

DEFAULT_CONFIG = pathlib.Path(__file__).resolve().parents[2] / "configs" / "sim" / "default.py"
IMAGE_SIZE = (1242, 375)  # (width, height) pixels of KITTI image 2
NEAR_PLANE = 0.1  # m, camera depth below which box edges are clipped
VAL_EVERY = 5  # frame i is in the validation split when i % VAL_EVERY == VAL_EVERY - 1
CLASS_NAME = "Car"

# The calibration of KITTI training frame 000000 (a constant of the sensor rig).
KITTI_CALIB = kitti.Calibration(
    P0=[[707.0493, 0.0, 604.0814, 0.0], [0.0, 707.0493, 180.5066, 0.0], [0.0, 0.0, 1.0, 0.0]],
    P1=[[707.0493, 0.0, 604.0814, -379.7842], [0.0, 707.0493, 180.5066, 0.0], [0.0, 0.0, 1.0, 0.0]],
    P2=[[707.0493, 0.0, 604.0814, 45.75831], [0.0, 707.0493, 180.5066, -0.3454157], [0.0, 0.0, 1.0, 0.004981016]],
    P3=[[707.0493, 0.0, 604.0814, -334.1081], [0.0, 707.0493, 180.5066, 2.33066], [0.0, 0.0, 1.0, 0.003201153]],
    R0_rect=[
        [0.9999128, 0.01009263, -0.008511932],
        [-0.01012729, 0.9999406, -0.004037671],
        [0.008470675, 0.004123522, 0.9999556],
    ],
    Tr_velo_to_cam=[
        [0.006927964, -0.9999722, -0.002757829, -0.02457729],
        [-0.001162982, 0.002749836, -0.9999955, -0.06127237],
        [0.9999753, 0.006931141, -0.001143899, -0.3321029],
    ],
    Tr_imu_to_velo=[
        [0.9999976, 0.0007553071, -0.002035826, -0.8086759],
        [-0.0007854027, 0.9998898, -0.01482298, 0.3195559],
        [0.002024406, 0.01482454, 0.9998881, -0.7997231],
    ],
)
# Box edges as pairs of ``geometry.box_corners_3d`` indices (bottom 0-3, top 4-7).
_BOX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """What a dataset is simulated from (hashable: a jit static argument)."""

    scenario: scenario_lib.ScenarioConfig
    lidar: lidar.LidarConfig


def frame_key(seed: int, index: int) -> jax.Array:
    """The PRNG key of frame ``index`` of the dataset with ``seed``."""
    return jax.random.fold_in(jax.random.key(seed), index)


@functools.partial(jax.jit, static_argnums=1)
def simulate(key: jax.Array, config: GenerateConfig) -> lidar.Scan:
    """The LiDAR scan of the scenario sampled from ``key`` (split into a scenario key
    and a scan key)."""
    k_scene, k_scan = jax.random.split(key)
    scene = scenario_lib.sample(k_scene, config.scenario)
    return lidar.scan(k_scan, scene, config.lidar)


def image_boxes(boxes: np.ndarray, calib: kitti.Calibration) -> tuple[np.ndarray, np.ndarray]:
    """KITTI ``bbox2d [K, 4]`` and ``truncated [K]`` of LiDAR-frame boxes ``[K, 7]``
    (see the module docstring). The rectangle bounds the box clipped to the near plane:
    the corners in front of it and the crossings of the edges through it."""
    corners = kitti.lidar_to_rect(np.asarray(geometry.box_corners_3d(np.asarray(boxes, np.float32))), calib)
    a, b = corners[:, _BOX_EDGES[:, 0]], corners[:, _BOX_EDGES[:, 1]]  # [K, 12, 3]
    crosses = (a[..., 2] > NEAR_PLANE) != (b[..., 2] > NEAR_PLANE)
    t = (NEAR_PLANE - a[..., 2]) / np.where(crosses, b[..., 2] - a[..., 2], 1.0)
    vertices = np.concatenate([corners, a + t[..., None] * (b - a)], 1)  # [K, 20, 3]
    keep = np.concatenate([corners[..., 2] > NEAR_PLANE, crosses], 1)  # [K, 20]
    uv = kitti.rect_to_image(np.where(keep[..., None], vertices, [0.0, 0.0, 1.0]), calib.P2)
    lo = np.where(keep[..., None], uv, np.inf).min(1)  # [K, 2]
    hi = np.where(keep[..., None], uv, -np.inf).max(1)
    limit = np.array(IMAGE_SIZE, np.float64) - 1.0
    lo_in, hi_in = np.clip(lo, 0.0, limit), np.clip(hi, 0.0, limit)
    area = np.prod(np.maximum(hi - lo, 0.0), -1)
    area_in = np.prod(np.maximum(hi_in - lo_in, 0.0), -1)
    visible = area_in > 0.0
    bbox2d = np.where(visible[:, None], np.concatenate([lo_in, hi_in], -1), -1.0)
    truncation = np.where(visible, 1.0 - area_in / np.where(visible, area, 1.0), 1.0)
    return bbox2d, truncation


def to_kitti_frame(scan: lidar.Scan, calib: kitti.Calibration = KITTI_CALIB) -> kitti.KittiFrame:
    """The KITTI frame of a scan: its valid points and a ``Car`` label for every valid
    vehicle with at least one point."""
    labels = jax.tree.map(np.asarray, scan.labels)
    keep = labels.valid & (labels.num_points >= 1)
    boxes = labels.boxes[keep].astype(np.float64)
    location, _, rotation_y = kitti.lidar_to_camera_boxes(boxes, calib)
    bbox2d, truncation = (x[keep] for x in image_boxes(labels.boxes, calib))  # all [V]: one shape, no retrace
    return kitti.KittiFrame(
        points=np.asarray(scan.points)[np.asarray(scan.valid)],
        boxes=boxes,
        names=[CLASS_NAME] * len(boxes),
        truncation=truncation,
        occlusion=occlusion_level(labels.occlusion[keep]),
        alpha=geometry.wrap_angle(rotation_y - np.arctan2(location[:, 0], location[:, 2])),
        bbox2d=bbox2d,
        score=np.full(len(boxes), np.nan),
        calib=calib,
    )


def is_finished(root: pathlib.Path, index: int) -> bool:
    """Whether all three files of frame ``index`` exist under the split dir ``root``."""
    return all(path.is_file() for path in kitti.frame_paths(root, index).values())


def splits(num_frames: int) -> dict[str, list[str]]:
    """The frame names of the train and val splits: every ``VAL_EVERY``-th frame is val."""
    names = [kitti.frame_name(i) for i in range(num_frames)]
    return {
        "train": [n for i, n in enumerate(names) if i % VAL_EVERY != VAL_EVERY - 1],
        "val": [n for i, n in enumerate(names) if i % VAL_EVERY == VAL_EVERY - 1],
    }


def _check_manifest(out: pathlib.Path, seed: int, config: GenerateConfig) -> None:
    """Records seed and configuration in ``out/generate.json``, or checks that they
    match the ones recorded by an earlier run."""
    manifest = {"seed": seed, "config": repr(config)}
    path = out / "generate.json"
    if path.is_file():
        recorded = json.loads(path.read_text())
        if recorded != manifest:
            raise ValueError(
                f"{path}: {out} was generated with another seed or configuration; "
                f"recorded {recorded}, requested {manifest}"
            )
    else:
        files.atomic_write(path, (json.dumps(manifest, indent=1) + "\n").encode())


def generate(out: str | pathlib.Path, num_frames: int, seed: int, config: GenerateConfig, progress: bool = True) -> int:
    """Writes the frames ``0 .. num_frames - 1`` that are not finished yet, then the
    split files (so they exist only once every frame does); returns how many frames
    were written."""
    out = files.output_dir(out, "--out")
    root = out / "training"
    _check_manifest(out, seed, config)
    files.remove_temp_files(out)
    todo = [i for i in range(num_frames) if not is_finished(root, i)]
    with tqdm(total=num_frames, initial=num_frames - len(todo), unit="frame", disable=not progress) as bar:
        for i in todo:
            kitti.save_frame(root, i, to_kitti_frame(simulate(frame_key(seed, i), config)))
            bar.update()
    for split, members in splits(num_frames).items():
        files.atomic_write(out / "ImageSets" / f"{split}.txt", "".join(f"{n}\n" for n in members).encode())
    return len(todo)


def default_config(config_path: str | pathlib.Path = DEFAULT_CONFIG, overrides: tuple[str, ...] = ()) -> GenerateConfig:
    """The scenario configuration of ``config_path`` with the KITTI HDL-64 LiDAR, then
    the ``scenario.NAME=VALUE`` / ``lidar.NAME=VALUE`` overrides."""
    base = GenerateConfig(scenario=config_lib.load_config(config_path), lidar=lidar.LidarConfig.hdl64())
    return config_lib.apply_overrides(base, overrides)
