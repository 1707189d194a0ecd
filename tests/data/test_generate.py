"""The simulated KITTI dataset generator: frames match the simulator for the documented
keys, reruns resume without touching finished frames, and frames depend only on the seed
and their index."""

import os
import shutil

import jax
import numpy as np
import pytest

from jaxav import files
from jaxav.data import generate, kitti
from jaxav.data.__main__ import main as data_main
from jaxav.sim import lidar
from jaxav.sim import scenario as scenario_lib

SMALL = ("lidar.channels=16", "lidar.columns=256")  # a coarse LiDAR keeps the test fast
NUM_FRAMES = 3


@pytest.fixture(scope="module")
def config():
    return generate.default_config(overrides=SMALL)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, config):
    out = tmp_path_factory.mktemp("sim")
    assert generate.generate(out, NUM_FRAMES, seed=7, config=config, progress=False) == NUM_FRAMES
    return out


def _files(out, index):
    return kitti.frame_paths(out / "training", index).values()


def _snapshot(out, index):
    return [(p.read_bytes(), p.stat().st_mtime_ns) for p in _files(out, index)]


def test_config_overrides(config):
    assert config.lidar == lidar.LidarConfig.hdl64(channels=16, columns=256)
    assert config.scenario == scenario_lib.ScenarioConfig()


def test_layout_and_splits(dataset):
    assert kitti.list_frames(dataset / "training") == ["000000", "000001", "000002"]
    assert (dataset / "ImageSets" / "train.txt").read_text().split() == ["000000", "000001", "000002"]
    assert (dataset / "ImageSets" / "val.txt").read_text() == ""
    split = generate.splits(12)
    assert split["val"] == ["000004", "000009"]
    assert sorted(split["train"] + split["val"]) == [f"{i:06d}" for i in range(12)]


@pytest.mark.parametrize("index", range(NUM_FRAMES))
def test_frames_match_simulator(dataset, config, index):
    """Oracle: the scenario and scan computed directly from fold_in(key(seed), i)."""
    k_scene, k_scan = jax.random.split(jax.random.fold_in(jax.random.key(7), index))
    scan = lidar.scan(k_scan, scenario_lib.sample(k_scene, config.scenario), config.lidar)
    frame = kitti.load_frame(dataset / "training", index)

    valid = np.asarray(scan.valid)
    np.testing.assert_allclose(frame.points, np.asarray(scan.points)[valid], atol=1e-4)
    labels = jax.tree.map(np.asarray, scan.labels)
    keep = labels.valid & (labels.num_points >= 1)
    assert keep.sum() > 0
    np.testing.assert_allclose(frame.boxes, labels.boxes[keep], atol=1e-4)
    assert list(frame.names) == ["Car"] * keep.sum()
    np.testing.assert_array_equal(frame.occlusion, np.digitize(labels.occlusion[keep], [0.3, 0.7]))
    assert np.all(np.isnan(frame.score))
    np.testing.assert_array_equal(frame.calib.P2, generate.KITTI_CALIB.P2)
    # 2D boxes: inside the image, or -1s with truncation 1 when out of view.
    seen = frame.bbox2d[:, 0] >= 0
    assert np.all((frame.bbox2d[seen, 2:] <= [1241, 374]) & (frame.bbox2d[seen, :2] <= frame.bbox2d[seen, 2:]))
    assert np.all(frame.bbox2d[~seen] == -1) and np.all(frame.truncation[~seen] == 1)
    assert np.all((frame.truncation >= 0) & (frame.truncation <= 1))
    behind = frame.boxes[:, 0] < -3  # boxes wholly behind the camera (cars are < 5 m long)
    assert not np.any(seen & behind)


def test_calibration_is_kitti_frame_0(kitti_root):
    calib = kitti.read_calib(kitti_root / "calib" / "000000.txt")
    for key in kitti.CALIB_SHAPES:
        np.testing.assert_array_equal(getattr(generate.KITTI_CALIB, key), getattr(calib, key))


def test_image_boxes():
    """A car ahead in the image centre, one behind, one cut by the image's left edge and
    one alongside the camera crossing its near plane."""
    boxes = np.array([
        [20.0, 0.0, -0.9, 4.0, 1.6, 1.5, 0.0],
        [-20.0, 0.0, -0.9, 4.0, 1.6, 1.5, 0.0],
        [10.0, 9.0, -0.9, 4.0, 1.6, 1.5, 0.0],
        [1.0, -2.5, -0.9, 4.0, 1.6, 1.5, 0.0],
    ])  # fmt: skip
    bbox2d, truncation = generate.image_boxes(boxes, generate.KITTI_CALIB)
    assert truncation[0] == 0.0 and 550 < bbox2d[0, 0] < bbox2d[0, 2] < 680
    assert truncation[1] == 1.0 and np.all(bbox2d[1] == -1)
    assert 0.0 < truncation[2] < 1.0 and bbox2d[2, 0] == 0.0
    assert 0.5 < truncation[3] < 1.0 and bbox2d[3, 2] == 1241.0


def test_resume(dataset, config, tmp_path):
    out = tmp_path / "resume"
    shutil.copytree(dataset, out)  # copy2 keeps mtimes
    before = {i: _snapshot(out, i) for i in range(NUM_FRAMES)}
    # A kill while frame 1 was written: no label file, a stale velodyne, a temp file.
    paths = kitti.frame_paths(out / "training", 1)
    paths["label_2"].unlink()
    (out / "ImageSets" / "train.txt").unlink()
    paths["velodyne"].write_bytes(b"\0" * 16)
    stray = paths["velodyne"].with_name(f".000001.bin.{os.getpid() + 1}.tmp")
    stray.write_bytes(b"half")
    # And frame 2 entirely missing.
    for path in _files(out, 2):
        path.unlink()
    assert generate.generate(out, NUM_FRAMES, seed=7, config=config, progress=False) == 2
    assert _snapshot(out, 0) == before[0]
    for i in (1, 2):
        assert [data for data, _ in _snapshot(out, i)] == [data for data, _ in before[i]]
    assert not stray.exists()
    assert not list(out.rglob("*.tmp"))
    assert (out / "ImageSets" / "train.txt").read_text().split() == ["000000", "000001", "000002"]
    # A finished dataset is left alone.
    assert generate.generate(out, NUM_FRAMES, seed=7, config=config, progress=False) == 0
    with pytest.raises(ValueError, match="another seed or configuration"):
        generate.generate(out, NUM_FRAMES, seed=8, config=config, progress=False)


class _Killed(BaseException):
    """A kill -9: nothing after it runs, no ``except`` or ``finally`` of the writer."""


WRITES = 1 + 3 * NUM_FRAMES + 2  # the manifest, three files a frame, the two split lists


@pytest.mark.parametrize("killed_at", sorted(np.random.default_rng(0).choice(WRITES, 3, replace=False).tolist()))
def test_a_run_killed_in_any_write_resumes_to_the_uninterrupted_dataset(dataset, config, tmp_path, monkeypatch,
                                                                        killed_at):
    """Killed half-way through its ``killed_at``-th file (half of the temporary file on
    the disk), then run again: every file equals the uninterrupted run's, bit for bit."""
    out, writes, write = tmp_path / "killed", [], files.atomic_write

    def write_or_die(path, data):
        writes.append(path)
        if len(writes) > killed_at:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.with_name(f".{path.name}.{os.getpid()}.tmp").write_bytes(data[: len(data) // 2])
            raise _Killed
        return write(path, data)

    monkeypatch.setattr(files, "atomic_write", write_or_die)
    with pytest.raises(_Killed):
        generate.generate(out, NUM_FRAMES, seed=7, config=config, progress=False)
    monkeypatch.undo()
    generate.generate(out, NUM_FRAMES, seed=7, config=config, progress=False)
    assert len(writes) == killed_at + 1 and WRITES == len(list(dataset.rglob("*.*")))
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == {
        p.relative_to(dataset): p.read_bytes() for p in dataset.rglob("*") if p.is_file()}


def test_deterministic_by_seed_and_independent_of_count(dataset, config, tmp_path):
    """The frames of a fresh 2-frame run, frame 0 rewritten after frame 1, equal the
    first two of the 3-frame run; another seed gives other frames."""
    out = tmp_path / "again"
    generate.generate(out, 2, seed=7, config=config, progress=False)
    for path in _files(out, 0):
        path.unlink()
    assert generate.generate(out, 2, seed=7, config=config, progress=False) == 1
    for i in range(2):
        assert [p.read_bytes() for p in _files(out, i)] == [p.read_bytes() for p in _files(dataset, i)]
    other = tmp_path / "other"
    data_main(["--out", str(other), "--num-frames", "1", "--seed", "8", *sum((["--set", s] for s in SMALL), [])])
    assert kitti.list_frames(other / "training") == ["000000"]
    velodyne = "training/velodyne/000000.bin"
    assert (other / velodyne).read_bytes() != (dataset / velodyne).read_bytes()


def test_cli_errors(tmp_path, capsys):
    with pytest.raises(SystemExit, match="no field 'beams'"):
        data_main(["--out", str(tmp_path), "--num-frames", "1", "--set", "lidar.beams=3"])
    with pytest.raises(SystemExit):
        data_main(["--out", str(tmp_path), "--num-frames", "-3"])
    assert "--num-frames -3: must be at least 1" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit, match=r"python -m jaxav.data: error: --out .*file: is a file, not a directory"):
        data_main(["--out", str(tmp_path / "file"), "--num-frames", "1", *sum((["--set", s] for s in SMALL), [])])
