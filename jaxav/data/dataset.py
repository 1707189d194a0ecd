"""Training and evaluation batches of fixed shape for the detector (host-side NumPy).

Two sources give the same ``Frame``s:

* ``KittiSource``: a KITTI-layout directory, real KITTI or ``python -m
  jaxav.data`` output, read with ``kitti.load_frame``. The split lists come
  from ``ImageSets/{train,val}.txt`` next to the split directory when that folder
  exists (a missing list, or a list naming a frame whose files are missing, is an
  error naming the path), else every frame of the directory is in every split.
* ``SimulatedSource``: frames simulated on the fly with ``generate.simulate`` from
  ``generate.frame_key(seed, i)``, so frame ``i`` is the frame ``i`` that ``python -m
  jaxav.data`` would write with the same seed and configuration; the train
  and val splits are ``generate.splits``. Vehicles with at least one LiDAR point are
  ``Car`` ground truth (as the generator labels them).

One pipeline, ``make_example(frame, rng, cfg, train)``, turns a frame into fixed-shape
arrays, in this order (the order of OpenPCDet's PointRCNN pipeline):

1. keep the boxes of ``cfg.classes`` with finite values (``DontCare`` and other
   classes are dropped);
2. train only: ground-truth sampling (when ``cfg.gt_sample_cars > 0`` and a
   ``Database`` is given), then random flip about the x axis, global rotation about
   z and global scaling (``augment``);
3. crop the points to ``cfg.point_range`` and, with ``cfg.field_of_view > 0``, to that
   view around the x axis (``in_view``); keep the boxes whose centre lies inside the crop
   in bird's-eye view and that hold at least ``cfg.min_points`` of the cropped points
   (``geometry.points_in_boxes``); keep the ``cfg.max_boxes`` nearest of those (in BEV
   distance from the sensor), sorted nearest first, and count the others in
   ``Batch.boxes_dropped``;
4. sample exactly ``cfg.num_points`` points (``sample_points``): with more points,
   all far points (range >= ``cfg.far_depth``) are kept and the near ones subsampled,
   as PointRCNN does; with fewer, every point is kept and the rest of the slots repeat
   randomly drawn points with ``point_valid = False`` (so a network that ignores the
   mask still sees plausible geometry; one that honours it sees the originals only).
   The kept points are shuffled, padding slots last.

Randomness: all host-side randomness is NumPy (``np.random.Generator``, PCG64) seeded
by ``np.random.SeedSequence`` from integer tuples, never from global state; JAX keys
are used only inside the simulator (``generate.frame_key``). The training stream is
the concatenation of one permutation of the split per epoch (``epoch_permutation``);
stream position ``p`` is frame ``perm_{p // n}[p % n]`` of epoch ``p // n``,
augmented with ``SeedSequence((seed, EXAMPLE_STREAM, p))``. Training batch ``k`` holds
positions ``k B .. k B + B - 1``, so it is a pure function of ``(seed, k)``: nothing is
dropped or padded, a batch may straddle two epochs, and a run resumed at step ``k``
gets exactly the batches an uninterrupted run gets. Evaluation batches go through the
split once in order (no augmentation) and pad the last batch with copies of its first
example marked ``frame_valid = False``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
from collections.abc import Iterator
from typing import Protocol

import jax
import numpy as np
from flax import struct

from jaxav import geometry
from jaxav.config import check_fields
from jaxav.data import generate, kitti
from jaxav.datatypes import occlusion_level
from jaxav.sim import lidar
from jaxav.sim import scenario as scenario_lib

SOURCES = ("simulated", "kitti")
KITTI_CAMERA_FOV = 81.4  # degrees, horizontal view of KITTI's left colour camera: 2 atan(1242 / 2 / 721.5)
SPLITS = ("train", "val", "all")
IMAGE_SETS = "ImageSets"
# First entries of the SeedSequence of each random stream (keeps the streams apart).
SHUFFLE_STREAM, EXAMPLE_STREAM, EVAL_STREAM = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Where frames come from and how they become batches (hashable; frozen)."""

    source: str = "simulated"  # 'simulated' (on the fly) or 'kitti' (a KITTI-layout directory)
    root: str = ""  # kitti: a dataset dir holding training/ (and ImageSets/), or a split dir holding velodyne/
    nonfinite_points: str = "error"  # kitti: points holding NaN or inf are an error naming the file, or "drop"
    label_column16: str = "score"  # kitti: the 16th label field is a detection score, or "ignore" (another tool's)
    sim: generate.GenerateConfig = generate.GenerateConfig(
        scenario=scenario_lib.ScenarioConfig(), lidar=lidar.LidarConfig.hdl64()
    )  # simulated: scenario and sensor
    sim_seed: int = 0  # simulated: frame i is simulated from generate.frame_key(sim_seed, i)
    sim_frames: int = 10000  # simulated: frames 0 .. sim_frames - 1, split as generate.splits
    classes: tuple[str, ...] = ("Car",)  # label classes kept as ground truth (one detector class)
    num_points: int = 16384  # N, points per frame
    max_boxes: int = 32  # G, ground-truth slots per frame
    point_range: tuple[float, float, float, float, float, float] = (0.0, -40.0, -3.0, 70.4, 40.0, 1.0)
    # (x_min, y_min, z_min, x_max, y_max, z_max) m, LiDAR frame; PointRCNN's front view
    # degrees; > 0 also crops points and boxes to the azimuths within +-field_of_view / 2 of the x axis:
    # KITTI labels cars only in its camera's view (KITTI_CAMERA_FOV), where PointRCNN also samples its points
    field_of_view: float = 0.0
    min_points: int = 1  # boxes with fewer cropped points are dropped
    far_depth: float = 40.0  # m, points at least this far (3D range) are kept first by sampling
    flip: bool = True  # train: flip about the x axis with probability 1/2
    rotation: tuple[float, float] = (-math.pi / 4, math.pi / 4)  # rad, train: uniform global rotation about z
    scaling: tuple[float, float] = (0.95, 1.05)  # train: uniform global scale factor
    gt_sample_cars: int = 0  # train: paste database boxes until a frame has this many (0: off)
    gt_sample_min_points: int = 5  # database entries need at least this many points
    gt_database_frames: int = 200  # the database is built from the first frames of the train split (0: all)

    def __post_init__(self):
        lo, hi = self.point_range[:3], self.point_range[3:]
        checks = [
            (self.source in SOURCES, "source", f"must be one of {SOURCES}"),
            (self.nonfinite_points in kitti.NON_FINITE, "nonfinite_points", f"must be one of {kitti.NON_FINITE}"),
            (self.label_column16 in kitti.LABEL_COLUMN16, "label_column16", f"must be one of {kitti.LABEL_COLUMN16}"),
            (self.sim_frames > 0, "sim_frames", "must be positive"),
            (self.num_points > 0, "num_points", "must be positive"),
            (self.max_boxes > 0, "max_boxes", "must be positive"),
            (len(self.point_range) == 6 and all(a < b for a, b in zip(lo, hi)), "point_range",
             "must be (x_min, y_min, z_min, x_max, y_max, z_max) with min < max"),
            (0.0 <= self.field_of_view <= 360.0, "field_of_view", "must lie in [0, 360] degrees (0: no crop)"),
            (self.min_points >= 0, "min_points", "must be >= 0"),
            (self.rotation[0] <= self.rotation[1], "rotation", "must be an increasing (min, max) pair"),
            (0.0 < self.scaling[0] <= self.scaling[1], "scaling", "must be an increasing positive (min, max) pair"),
            (self.gt_sample_cars >= 0, "gt_sample_cars", "must be >= 0"),
            (self.gt_database_frames >= 0, "gt_database_frames", "must be >= 0"),
        ]  # fmt: skip
        check_fields(self, checks)


# ----------------------------------------------------------------------------- frames


@dataclasses.dataclass(frozen=True, eq=False)
class Frame:
    """One frame as a source gives it: every labelled object, LiDAR frame."""

    UNKNOWN = -1.0  # occluded_fraction where the source has KITTI levels only

    frame_id: int
    points: np.ndarray  # [P, 4] float32 (x, y, z, intensity)
    boxes: np.ndarray  # [K, 7] float64 (x, y, z, l, w, h, yaw); NaN for DontCare
    names: np.ndarray  # [K] str class names
    occlusion: np.ndarray  # [K] int32 KITTI level: 0 visible, 1 partly, 2 largely occluded, 3 unknown
    occluded_fraction: np.ndarray  # [K] float64 in [0, 1], or UNKNOWN


class Source(Protocol):
    """An indexable split: ``len(source)`` frames, ``source.frame(i)`` for ``i`` in
    ``range(len(source))``, and ``source.frame_id(i)``, that frame's id, without reading it."""

    def __len__(self) -> int: ...

    def frame(self, index: int) -> Frame: ...

    def frame_id(self, index: int) -> int: ...


@dataclasses.dataclass(frozen=True, eq=False)
class KittiSource:
    """The frames ``names`` of the KITTI split directory ``root``."""

    root: pathlib.Path  # holds velodyne/, calib/ and (except for a testing split) label_2/
    names: tuple[str, ...]  # 6-digit frame ids
    nonfinite: str = "error"  # points holding NaN or inf: an error naming the file, or "drop" (kitti.read_velodyne)
    column16: str = "score"  # the 16th label field: a detection score, or "ignore" (kitti.read_labels)

    def __len__(self) -> int:
        return len(self.names)

    def frame_id(self, index: int) -> int:
        return int(self.names[index])

    def frame(self, index: int) -> Frame:
        f = kitti.load_frame(self.root, self.names[index], self.nonfinite, self.column16)
        return Frame(
            frame_id=self.frame_id(index),
            points=f.points,
            boxes=f.boxes,
            names=f.names,
            occlusion=f.occlusion,
            occluded_fraction=np.full(len(f.names), Frame.UNKNOWN),
        )


@dataclasses.dataclass(frozen=True, eq=False)
class SimulatedSource:
    """Frames ``indices`` of the simulated dataset ``(config, seed)``."""

    config: generate.GenerateConfig
    seed: int
    indices: np.ndarray  # [F] int frame indices

    def __len__(self) -> int:
        return len(self.indices)

    def frame_id(self, index: int) -> int:
        return int(self.indices[index])

    def frame(self, index: int) -> Frame:
        frame_id = self.frame_id(index)
        scan = jax.tree.map(np.asarray, generate.simulate(generate.frame_key(self.seed, frame_id), self.config))
        labels = scan.labels
        keep = labels.valid & (labels.num_points >= 1)
        return Frame(
            frame_id=frame_id,
            points=scan.points[scan.valid],
            boxes=labels.boxes[keep].astype(np.float64),
            names=np.full(int(keep.sum()), generate.CLASS_NAME),
            occlusion=occlusion_level(labels.occlusion[keep]),
            occluded_fraction=labels.occlusion[keep].astype(np.float64),
        )


def kitti_source(root: str | os.PathLike, split: str, nonfinite: str = "error", column16: str = "score"
                 ) -> KittiSource:
    """The ``split`` ('train', 'val' or 'all') of a KITTI-layout directory: ``root`` is
    either a dataset directory holding ``training/`` or a split directory holding
    ``velodyne/``; split lists are read from ``ImageSets/`` next to the split directory
    when it exists (see the module docstring). Raises ``KittiFormatError`` naming the
    path for a directory without frames, a missing split list, or a listed frame whose
    velodyne or calib file is missing."""
    if split not in SPLITS:
        raise ValueError(f"split {split!r}: expected one of {SPLITS}")
    root = pathlib.Path(root)
    split_dir = root / "training" if (root / "training").is_dir() else root
    available = kitti.list_frames(split_dir)
    if not available:
        raise kitti.KittiFormatError(f"{split_dir / kitti.VELODYNE_DIR}: no frames (no NNNNNN.bin files)")
    image_sets = split_dir.parent / IMAGE_SETS
    if split == "all" or not image_sets.is_dir():
        return KittiSource(split_dir, tuple(available), nonfinite, column16)
    list_path = image_sets / f"{split}.txt"
    if not list_path.is_file():
        raise kitti.KittiFormatError(f"{list_path}: no such split list (its folder {image_sets} exists)")
    names = tuple(kitti.frame_name(n) for n in list_path.read_text().split())
    for name in names:
        for sub in (kitti.VELODYNE_DIR, kitti.CALIB_DIR):
            path = kitti.frame_paths(split_dir, name)[sub]
            if not path.is_file():
                raise kitti.KittiFormatError(f"{list_path}: frame {name} is listed but {path} does not exist")
    return KittiSource(split_dir, names, nonfinite, column16)


def simulated_source(config: generate.GenerateConfig, seed: int, num_frames: int, split: str) -> SimulatedSource:
    """The ``split`` ('train', 'val' or 'all') of the simulated dataset of ``num_frames``
    frames, split as ``generate.splits``."""
    if split not in SPLITS:
        raise ValueError(f"split {split!r}: expected one of {SPLITS}")
    if split == "all":
        indices = np.arange(num_frames)
    else:
        indices = np.array([int(n) for n in generate.splits(num_frames)[split]], dtype=np.int64)
    return SimulatedSource(config, seed, indices)


def make_source(cfg: DataConfig, split: str) -> Source:
    """The ``split`` of the source ``cfg`` names."""
    if cfg.source == "kitti":
        if not cfg.root:
            raise ValueError("DataConfig.root='': must name a directory when source='kitti'")
        return kitti_source(cfg.root, split, cfg.nonfinite_points, cfg.label_column16)
    return simulated_source(cfg.sim, cfg.sim_seed, cfg.sim_frames, split)


# ----------------------------------------------------------------------------- geometry helpers


def _bucket(n: int, minimum: int = 16) -> int:
    """The power of two >= max(n, minimum): padded sizes keep the jitted helpers to few
    shapes (compilations)."""
    return max(1 << max(n - 1, 0).bit_length(), minimum)


def _pad_rows(x: np.ndarray, rows: int) -> np.ndarray:
    return np.concatenate([x, np.zeros((rows - len(x),) + x.shape[1:], x.dtype)], 0)


_overlap_matrix_jit = jax.jit(jax.vmap(jax.vmap(geometry.bev_boxes_overlap, (None, 0)), (0, None)))


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Membership ``[P, K]`` bool of points ``[P, >=3]`` in boxes ``[K, 7]``:
    ``geometry.points_in_boxes`` on the candidates only, the points inside some box's
    bird's-eye-view bounding square (found by a binary search on the x-sorted points),
    with shapes padded to powers of two."""
    p, k = len(points), len(boxes)
    inside = np.zeros((p, k), bool)
    if p == 0 or k == 0:
        return inside
    half = 0.5 * np.hypot(boxes[:, 3], boxes[:, 4]) + 1e-3  # BEV circumradius, with float slack
    order = np.argsort(points[:, 0], kind="stable")
    xs = points[order, 0]
    lo, hi = np.searchsorted(xs, boxes[:, 0] - half, "left"), np.searchsorted(xs, boxes[:, 0] + half, "right")
    slabs = [order[a:b] for a, b in zip(lo, hi)]
    near = [s[np.abs(points[s, 1] - y) <= r] for s, y, r in zip(slabs, boxes[:, 1], half)]
    candidates = np.unique(np.concatenate(near))
    if len(candidates) == 0:
        return inside
    pts = _pad_rows(np.asarray(points[candidates, :3], np.float32), _bucket(len(candidates), 4096))
    bxs = _pad_rows(np.asarray(boxes, np.float32), _bucket(k))
    inside[candidates] = np.asarray(geometry.points_in_boxes(pts, bxs))[: len(candidates), :k]
    return inside


def bev_overlaps(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Pairwise bird's-eye-view overlap ``[A, B]`` bool (``geometry.bev_boxes_overlap``)."""
    a, b = len(boxes_a), len(boxes_b)
    if a == 0 or b == 0:
        return np.zeros((a, b), bool)
    pad_a = _pad_rows(np.asarray(boxes_a, np.float32), _bucket(a))
    pad_b = _pad_rows(np.asarray(boxes_b, np.float32), _bucket(b))
    return np.asarray(_overlap_matrix_jit(pad_a, pad_b))[:a, :b]


# ----------------------------------------------------------------------------- augmentation


def flip_y(points: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mirror about the x axis: ``y -> -y`` for points ``[P, 4]`` and boxes ``[K, 7]``,
    ``yaw -> -yaw`` (wrapped)."""
    points, boxes = points.copy(), boxes.copy()
    points[:, 1] *= -1.0
    boxes[:, 1] *= -1.0
    boxes[:, 6] = geometry.wrap_angle(-boxes[:, 6])
    return points, boxes


def rotate_z(points: np.ndarray, boxes: np.ndarray, angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation by ``angle`` (rad, counter-clockwise) about the sensor's z axis."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    points, boxes = points.copy(), boxes.copy()
    points[:, :2] = points[:, :2] @ rot.T
    boxes[:, :2] = boxes[:, :2] @ rot.T
    boxes[:, 6] = geometry.wrap_angle(boxes[:, 6] + angle)
    return points, boxes


def scale(points: np.ndarray, boxes: np.ndarray, factor: float) -> tuple[np.ndarray, np.ndarray]:
    """Scaling of positions and box sizes by ``factor`` about the sensor."""
    points, boxes = points.copy(), boxes.copy()
    points[:, :3] *= factor
    boxes[:, :6] *= factor
    return points, boxes


def augment(
    points: np.ndarray, boxes: np.ndarray, rng: np.random.Generator, cfg: DataConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Random flip (probability 1/2 when ``cfg.flip``), then rotation uniform in
    ``cfg.rotation``, then scaling uniform in ``cfg.scaling`` of points ``[P, 4]`` and
    boxes ``[K, 7]``; the three draws are made whatever the switches."""
    do_flip = rng.random() < 0.5
    angle = rng.uniform(*cfg.rotation)
    factor = rng.uniform(*cfg.scaling)
    if cfg.flip and do_flip:
        points, boxes = flip_y(points, boxes)
    points, boxes = rotate_z(points, boxes, angle)
    return scale(points, boxes, factor)


# ----------------------------------------------------------------------------- ground-truth sampling


@dataclasses.dataclass(frozen=True, eq=False)
class Database:
    """Ground-truth boxes with the points inside them, from training frames, for
    pasting into other frames (``paste_ground_truth``)."""

    boxes: np.ndarray  # [D, 7] float64, LiDAR frame of the frame each comes from
    names: np.ndarray  # [D] str class names
    occlusion: np.ndarray  # [D] int32 KITTI level
    occluded_fraction: np.ndarray  # [D] float64, or Frame.UNKNOWN
    points: np.ndarray  # [M, 4] float32, the points of all entries concatenated
    offsets: np.ndarray  # [D + 1] int64, entry d owns points[offsets[d]:offsets[d + 1]]

    def __len__(self) -> int:
        return len(self.boxes)


def _kept_objects(frame: Frame, cfg: DataConfig) -> np.ndarray:
    """Mask ``[K]`` of the objects of ``cfg.classes`` with finite box values."""
    return np.isin(frame.names, cfg.classes) & np.all(np.isfinite(frame.boxes), -1)


def build_database(source: Source, cfg: DataConfig) -> Database:
    """The kept-class boxes holding at least ``cfg.gt_sample_min_points`` points, with
    those points, of the first ``cfg.gt_database_frames`` frames of ``source`` (all
    when 0)."""
    count = len(source) if cfg.gt_database_frames == 0 else min(cfg.gt_database_frames, len(source))
    boxes, names, occlusion, fraction, chunks = [], [], [], [], []
    for i in range(count):
        frame = source.frame(i)
        keep = np.flatnonzero(_kept_objects(frame, cfg))
        inside = points_in_boxes(frame.points, frame.boxes[keep])
        enough = inside.sum(0) >= cfg.gt_sample_min_points
        chosen = keep[enough]
        boxes.append(frame.boxes[chosen])
        names.append(frame.names[chosen])
        occlusion.append(frame.occlusion[chosen])
        fraction.append(frame.occluded_fraction[chosen])
        chunks += [frame.points[inside[:, k]] for k in np.flatnonzero(enough)]
    sizes = [len(c) for c in chunks]
    return Database(
        boxes=np.concatenate(boxes).reshape(-1, 7),
        names=np.concatenate(names).astype(str),
        occlusion=np.concatenate(occlusion).astype(np.int32),
        occluded_fraction=np.concatenate(fraction),
        points=np.concatenate(chunks).reshape(-1, 4) if chunks else np.zeros((0, 4), np.float32),
        offsets=np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)]).astype(np.int64),
    )


def paste_ground_truth(frame: Frame, database: Database, rng: np.random.Generator, cfg: DataConfig) -> Frame:
    """Ground-truth sampling (OpenPCDet's ``gt_sampling``): draws as many database
    entries as the frame lacks kept-class boxes to reach ``cfg.gt_sample_cars``,
    without replacement, and pastes, in draw order, each whose box overlaps in BEV
    neither a box of the frame (any class; DontCare has none) nor an entry pasted
    before it: the scene's points inside the pasted box are removed and the entry's
    points added. Entries stay where they were in their own frame (their points are
    tied to the sensor's viewpoint); rejected draws are not replaced."""
    need = min(cfg.gt_sample_cars - int(_kept_objects(frame, cfg).sum()), len(database))
    if need <= 0:
        return frame
    draw = rng.choice(len(database), need, replace=False)
    candidates = database.boxes[draw]
    scene = frame.boxes[np.all(np.isfinite(frame.boxes), -1)]
    hits_scene = bev_overlaps(candidates, scene).any(1)
    between = bev_overlaps(candidates, candidates)
    accepted: list[int] = []
    for i in range(need):
        if not hits_scene[i] and not between[i, accepted].any():
            accepted.append(i)
    if not accepted:
        return frame
    chosen = draw[accepted]
    pasted = database.boxes[chosen]
    outside = ~points_in_boxes(frame.points, pasted).any(1)
    entry_points = [database.points[database.offsets[d] : database.offsets[d + 1]] for d in chosen]
    return Frame(
        frame_id=frame.frame_id,
        points=np.concatenate([frame.points[outside], *entry_points]),
        boxes=np.concatenate([frame.boxes, pasted]),
        names=np.concatenate([frame.names, database.names[chosen]]),
        occlusion=np.concatenate([frame.occlusion, database.occlusion[chosen]]),
        occluded_fraction=np.concatenate([frame.occluded_fraction, database.occluded_fraction[chosen]]),
    )


# ----------------------------------------------------------------------------- examples


def sample_points(
    points: np.ndarray, num: int, far_depth: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Exactly ``num`` points of ``points [P, 4]``, and their validity ``[num]``.

    ``P >= num``: every point at range >= ``far_depth`` is kept (a random ``num`` of
    them if there are more) and the rest are drawn from the near points without
    replacement, all valid. ``P < num``: every point, then ``num - P`` points drawn
    with replacement marked invalid (zeros when ``P = 0``). Kept points are shuffled;
    padding comes last."""
    p = len(points)
    if p >= num:
        depth = np.linalg.norm(points[:, :3], axis=1)
        far, near = np.flatnonzero(depth >= far_depth), np.flatnonzero(depth < far_depth)
        if len(far) >= num:
            chosen = rng.choice(far, num, replace=False)
        else:
            chosen = np.concatenate([rng.choice(near, num - len(far), replace=False), far])
        return points[rng.permutation(chosen)], np.ones(num, bool)
    valid = np.arange(num) < p
    if p == 0:
        return np.zeros((num, 4), np.float32), valid
    chosen = np.concatenate([rng.permutation(p), rng.choice(p, num - p, replace=True)])
    return points[chosen], valid


def _in_range(xyz: np.ndarray, point_range: tuple[float, ...]) -> np.ndarray:
    lo, hi = np.array(point_range[: xyz.shape[1]]), np.array(point_range[3 : 3 + xyz.shape[1]])
    return np.all((xyz >= lo) & (xyz <= hi), -1)


def in_view(xy: np.ndarray, field_of_view: float) -> np.ndarray:
    """Whether points ``[..., 2]`` (BEV) lie within ``field_of_view`` degrees centred on
    the x axis (all of them for 0, no crop)."""
    if field_of_view <= 0.0:
        return np.ones(xy.shape[:-1], bool)
    return np.abs(np.degrees(np.arctan2(xy[..., 1], xy[..., 0]))) <= 0.5 * field_of_view


def _in_crop(xyz: np.ndarray, cfg: DataConfig) -> np.ndarray:
    return _in_range(xyz, cfg.point_range) & in_view(xyz[..., :2], cfg.field_of_view)


def make_example(
    frame: Frame, rng: np.random.Generator, cfg: DataConfig, train: bool, database: Database | None = None
) -> dict[str, np.ndarray]:
    """The fixed-shape arrays of one frame (the ``Batch`` fields without the batch
    axis): the pipeline of the module docstring. ``database`` is used for ground-truth
    sampling when ``train`` and ``cfg.gt_sample_cars > 0``. Draws from ``rng`` in a
    fixed order, so the result is a pure function of ``(frame, rng state, cfg, train)``."""
    if train and cfg.gt_sample_cars > 0 and database is not None:
        frame = paste_ground_truth(frame, database, rng, cfg)
    keep = _kept_objects(frame, cfg)
    points, boxes = frame.points, frame.boxes[keep]
    occlusion, fraction = frame.occlusion[keep], frame.occluded_fraction[keep]
    if train:
        points, boxes = augment(points, boxes, rng, cfg)

    points = points[_in_crop(points[:, :3], cfg)]
    num_points = points_in_boxes(points, boxes).sum(0)
    good = _in_crop(boxes[:, :2], cfg) & (num_points >= cfg.min_points)
    distance = np.hypot(boxes[:, 0], boxes[:, 1])
    order = np.flatnonzero(good)[np.argsort(distance[good], kind="stable")]
    kept, dropped = order[: cfg.max_boxes], max(len(order) - cfg.max_boxes, 0)

    g = cfg.max_boxes
    sampled, point_valid = sample_points(points.astype(np.float32), cfg.num_points, cfg.far_depth, rng)
    return {
        "points": sampled.astype(np.float32),
        "point_valid": point_valid,
        "boxes": _pad_rows(boxes[kept].astype(np.float32), g),
        "box_valid": np.arange(g) < len(kept),
        "num_points": _pad_rows(num_points[kept].astype(np.int32), g),
        "occlusion": _pad_rows(occlusion[kept].astype(np.int32), g),
        "occluded_fraction": _pad_rows(fraction[kept].astype(np.float32), g),
        "distance": _pad_rows(distance[kept].astype(np.float32), g),
        "frame_id": np.int32(frame.frame_id),
        "frame_valid": np.bool_(True),
        "boxes_dropped": np.int32(dropped),
    }


# ----------------------------------------------------------------------------- batches


@struct.dataclass
class Batch:
    """A batch of frames with fixed capacities; NumPy arrays (``jax.device_put`` it).
    Fields of invalid box slots are zero."""

    points: np.ndarray  # [B, N, 4] float32 (x, y, z, intensity), LiDAR frame
    point_valid: np.ndarray  # [B, N] bool, an original point (False: padding, see sample_points)
    boxes: np.ndarray  # [B, G, 7] float32 ground truth (x, y, z, l, w, h, yaw), nearest first
    box_valid: np.ndarray  # [B, G] bool
    num_points: np.ndarray  # [B, G] int32 points of the cropped frame inside the box (before sampling)
    occlusion: np.ndarray  # [B, G] int32 KITTI level 0 / 1 / 2 (3 unknown)
    occluded_fraction: np.ndarray  # [B, G] float32 in [0, 1]; Frame.UNKNOWN (-1) for KITTI-layout sources
    distance: np.ndarray  # [B, G] float32 m, BEV distance of the box centre from the sensor
    frame_id: np.ndarray  # [B] int32 frame index in its dataset
    frame_valid: np.ndarray  # [B] bool, False for the padding of the last evaluation batch
    boxes_dropped: np.ndarray  # [B] int32 boxes that passed the filters but exceeded max_boxes


def collate(examples: list[dict[str, np.ndarray]]) -> Batch:
    """Stacks ``make_example`` outputs into a ``Batch``."""
    return Batch(**{name: np.stack([e[name] for e in examples]) for name in examples[0]})


def epoch_permutation(num_frames: int, seed: int, epoch: int) -> np.ndarray:
    """The order ``[num_frames]`` in which the training stream visits the frames in
    ``epoch``."""
    return np.random.default_rng(np.random.SeedSequence((seed, SHUFFLE_STREAM, epoch))).permutation(num_frames)


def num_steps(num_frames: int, batch_size: int, epochs: float) -> int:
    """Training steps that cover ``epochs`` passes over ``num_frames`` frames."""
    return math.ceil(epochs * num_frames / batch_size)


def train_batch(
    source: Source, cfg: DataConfig, batch_size: int, seed: int, step: int, database: Database | None = None
) -> Batch:
    """Training batch ``step``: stream positions ``step * batch_size`` onwards (see the
    module docstring), augmented; a pure function of ``(seed, step)``."""
    n = len(source)
    if n == 0:
        raise ValueError("the source has no frames")
    examples, perms = [], {}
    for position in range(step * batch_size, (step + 1) * batch_size):
        epoch, slot = divmod(position, n)
        if epoch not in perms:
            perms[epoch] = epoch_permutation(n, seed, epoch)
        rng = np.random.default_rng(np.random.SeedSequence((seed, EXAMPLE_STREAM, position)))
        examples.append(make_example(source.frame(int(perms[epoch][slot])), rng, cfg, True, database))
    return collate(examples)


def eval_batch(source: Source, cfg: DataConfig, batch_size: int, seed: int, index: int) -> Batch:
    """Evaluation batch ``index``: frames ``index * batch_size`` onwards in split order,
    not augmented (point sampling seeded by ``(seed, frame position)``); slots past the
    end of the split repeat the batch's first example with ``frame_valid = False``."""
    start = index * batch_size
    stop = min(start + batch_size, len(source))
    if start >= stop:
        raise IndexError(f"evaluation batch {index} is past the end of a split of {len(source)} frames")
    examples = [
        make_example(source.frame(i), np.random.default_rng(np.random.SeedSequence((seed, EVAL_STREAM, i))), cfg, False)
        for i in range(start, stop)
    ]
    examples += [{**examples[0], "frame_valid": np.bool_(False)}] * (batch_size - len(examples))
    return collate(examples)


def batches(
    source: Source,
    cfg: DataConfig,
    batch_size: int,
    seed: int,
    train: bool = True,
    start_step: int = 0,
    database: Database | None = None,
) -> Iterator[Batch]:
    """Batches from ``start_step`` on: training batches for ever (``train_batch``), or
    the ``ceil(len(source) / batch_size)`` evaluation batches (``eval_batch``). For
    training with ``cfg.gt_sample_cars > 0`` and no ``database``, one is built from
    ``source`` first."""
    if train:
        if cfg.gt_sample_cars > 0 and database is None:
            database = build_database(source, cfg)
        step = start_step
        while True:
            yield train_batch(source, cfg, batch_size, seed, step, database)
            step += 1
    else:
        for index in range(start_step, math.ceil(len(source) / batch_size)):
            yield eval_batch(source, cfg, batch_size, seed, index)
