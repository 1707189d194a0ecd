"""The first frame's perception coverage around the ego (``jaxav.closed_loop.coverage``,
``python -m eval coverage``): vehicle positions in the ego's frame against a NumPy
rotation, a perception that holds every vehicle (ground truth) and one that drops the
vehicles of one band, binned as built."""

import json

import jax
import numpy as np

from eval.__main__ import main
from jaxav.closed_loop import coverage
from jaxav.closed_loop.perceive import PerceptionConfig, make_perceive
from jaxav.sim.scenario import ScenarioConfig, sample

SCENES = 8


def _scenes():
    keys = jax.random.split(jax.random.key(3), SCENES)
    return keys, jax.vmap(lambda k: sample(k, ScenarioConfig(num_vehicles=(12, 16))))(keys)


def test_ground_truth_holds_every_vehicle_at_its_ego_frame_position():
    keys, scenes = _scenes()
    found = coverage.perceived_at_start(make_perceive(PerceptionConfig(mode="ground_truth", num_obstacles=16)), keys,
                                        scenes)
    ego, boxes, valid = (np.asarray(x) for x in (scenes.ego_state, scenes.vehicles.boxes, scenes.vehicles.valid))
    d = boxes[..., :2] - ego[:, None, :2]
    c, s = np.cos(ego[:, 2:3]), np.sin(ego[:, 2:3])
    np.testing.assert_allclose(found["lon"], (c * d[..., 0] + s * d[..., 1])[valid], atol=1e-4)
    np.testing.assert_allclose(found["lat"], (-s * d[..., 0] + c * d[..., 1])[valid], atol=1e-4)
    assert found["perceived"].all() and len(found["perceived"]) == valid.sum()


def test_a_perception_blind_in_one_band_is_reported_there_only():
    keys, scenes = _scenes()
    truth = make_perceive(PerceptionConfig(mode="ground_truth", num_obstacles=16))

    def blind_ahead(key, scenario):  # drops the beliefs 0-2 m ahead of the ego's centre
        belief = truth(key, scenario)
        lon = (belief.centre - scenario.ego_state[:2]) @ np.array([1.0, 0.0])  # the scenes' egos face +x
        return belief.replace(valid=belief.valid & ~((lon >= 0.0) & (lon < 2.0)))

    assert np.allclose(np.asarray(scenes.ego_state[:, 2]), 0.0)
    found = coverage.perceived_at_start(blind_ahead, keys, scenes)
    rows = coverage.coverage_table(found, lon_edges=(-40.0, 0.0, 2.0, 40.0), lat_band=20.0)
    assert [r["perceived"] for r in rows] == [1.0, 0.0, 1.0]
    band = (found["lon"] >= 0.0) & (found["lon"] < 2.0)
    assert rows[1]["vehicles"] == band.sum() > 0
    assert "| 0 to 2 |" in coverage.format_coverage(rows)


def test_coverage_command_writes_the_table_the_record_and_the_figure(tmp_path, capsys):
    assert main(["coverage", "--config", "configs/eval/tiny.py", "--scenes", "2", "--out", str(tmp_path)]) == 0
    assert "| -2 to 0 |" in capsys.readouterr().out
    record = json.loads((tmp_path / "coverage.json").read_text())
    assert record["perception"] == "ground_truth" and record["scenes_per_set"] == 2
    assert all(r["perceived"] in (None, 1.0) for r in record["rows"])
    assert (tmp_path / "coverage.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "coverage.md").read_text().startswith("| vehicle centre")
