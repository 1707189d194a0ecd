"""``python -m eval map`` end to end on the example map: its table, JSON and figure, and a
one-line error naming the file and field for a bad map."""

import json
import pathlib

import pytest

from eval.__main__ import main

ROOT = pathlib.Path(__file__).resolve().parents[1]
MAP = ROOT / "configs" / "maps" / "l_crossing.json"
PU_RRT = ROOT / "configs" / "planner" / "pu_rrt.py"


def test_map_command_writes_the_table_json_and_figure(tmp_path, capsys):
    out = tmp_path / "map"
    assert main(["map", "--map", str(MAP), "--planners", str(PU_RRT), "--trials", "2", "--out", str(out)]) == 0
    record = json.loads((out / "map.json").read_text())
    (row,) = record["planners"]
    assert row["planner"] == "pu_rrt" and row["trials"] == 2 and sum(row["status"].values()) == 2
    assert row["poses_checked"] > 2 * 11 * 10 and row["poses_off_area"] == 0 and row["poses_overlapping_obstacles"] == 0
    assert (out / "map.png").stat().st_size > 10_000
    assert "| pu_rrt |" in capsys.readouterr().out


def test_a_bad_map_is_a_one_line_error(tmp_path, capsys):
    doc = json.loads(MAP.read_text())
    doc["area"]["bounds"] = [0, 0, -1, 5]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(SystemExit) as exit_info:
        main(["map", "--map", str(bad), "--planners", str(PU_RRT), "--trials", "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and f"{bad}: area.bounds = [0.0, 0.0, -1.0, 5.0] must have x_min < x_max" in err
