"""``python -m eval.bench all``: every benchmark in one JSON, a failed one recorded
without losing the others, a spent budget skipping the rest, bad options refused."""

import json

import pytest

import eval.bench.lidar
from eval.bench import all as bench_all
from eval.bench.__main__ import _benchmarks, main

TINY_LIDAR = "lidar=--vehicles 2 --channels 4 --columns 64 --repeats 1 --naive-repeats 1"


def test_all_runs_every_other_benchmark():
    assert set(bench_all.NAMES) == set(_benchmarks()) - {"all"}


def test_one_json_holds_each_benchmark_a_failed_one_and_the_skipped(capsys, monkeypatch):
    assert main(["all", "--only", "lidar", "--with", TINY_LIDAR]) == 0
    record = json.loads(capsys.readouterr().out)
    lidar = record["benchmarks"]["lidar"]
    assert record["benchmark"] == "all" and record["skipped"] == [] and lidar["wall_s"] >= 0
    assert "error" not in lidar and (lidar["scene"]["vehicles"], lidar["scene"]["columns"]) == (2, 64)

    def broken(args):
        raise RuntimeError("out of memory")

    monkeypatch.setattr(eval.bench.lidar, "run", broken)
    assert main(["all", "--only", "lidar", "--with", TINY_LIDAR]) == 0
    assert json.loads(capsys.readouterr().out)["benchmarks"]["lidar"]["error"] == "RuntimeError: out of memory"

    assert main(["all", "--only", "lidar", "planner", "--budget-s", "0"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["benchmarks"] == {} and record["skipped"] == ["lidar", "planner"]


@pytest.mark.parametrize("option, message", [("nothing=--x 1", "expected NAME="), ("lidar", "expected NAME=")])
def test_a_bad_with_option_is_an_error_naming_it(option, message):
    with pytest.raises(SystemExit, match=f"--with '{option}': {message}"):
        main(["all", "--with", option])


def test_an_unknown_option_of_a_benchmark_is_refused_before_any_runs(capsys):
    with pytest.raises(SystemExit):
        main(["all", "--with", "lidar=--no-such-option 3"])
    assert "--no-such-option" in capsys.readouterr().err
