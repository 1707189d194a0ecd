"""``python -m train`` on the tiny configuration: end to end in this process (three
phases, checkpoints, logs, evaluation, model); a run resumed from an earlier checkpoint,
and a run of the command line killed with ``kill -9`` and resumed, both end where the
uninterrupted run ends; clear configuration errors. (The data-parallel step on two
devices: ``tests/test_two_devices.py``.)

The resumed runs reuse the compiled steps (``step.make_train_step`` is cached per
configuration); the killed subprocess loads them from the suite's compilation cache."""

import json
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
from flax import nnx

from jaxav import checkpoint
from jaxav.config import ConfigError
from train import config as train_config
from train.__main__ import main
from train.log import read_records, to_json
from train import step as step_lib
from train.trainer import TrainingError, train_and_evaluate

ROOT = pathlib.Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "train" / "tiny.py"
KEEP = ["keep_checkpoints=4"]  # bookkeeping (may change on resume): all 4 checkpoints of the 8 steps stay
TIMEOUT = 600  # s for the subprocess


def _records(workdir: pathlib.Path) -> list[dict]:
    """The records of metrics.jsonl without the timing."""
    return [{k: v for k, v in r.items() if k != "steps_per_s"} for r in read_records(workdir / "metrics.jsonl")]


def _assert_same_run(workdir: pathlib.Path, reference: pathlib.Path) -> None:
    """The same final parameters (bit for bit), logs and evaluation."""
    a = nnx.state(checkpoint.load_model(workdir / "model"))
    b = nnx.state(checkpoint.load_model(reference / "model"))
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    assert _records(workdir) == _records(reference)
    assert (workdir / "eval.json").read_text() == (reference / "eval.json").read_text()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("uninterrupted")
    train_and_evaluate(train_config.load(TINY, KEEP), workdir)
    return workdir


@pytest.mark.slow
def test_tiny_config_trains_end_to_end(uninterrupted):
    cfg = train_config.load(TINY, KEEP)
    workdir = uninterrupted
    # 16 train frames, 2 a step: 4 + 2 + 2 steps; checkpoints every 2 steps.
    assert sorted(int(p.name) for p in (workdir / "checkpoints").iterdir()) == [2, 4, 6, 8]
    records = read_records(workdir / "metrics.jsonl")
    train = [r for r in records if r["split"] == "train"]
    assert [r["step"] for r in train] == list(range(1, 9))
    assert [r["phase"] for r in train] == ["rpn"] * 4 + ["rcnn"] * 2 + ["aleatoric"] * 2
    assert all(np.isfinite(r["loss"]) for r in train)
    assert "aleatoric" in train[-1] and "rpn_cls" in train[0] and "rcnn_cls" not in train[0]
    assert train[0]["lr"] == pytest.approx(cfg.learning_rate / cfg.div_factor)  # one-cycle warm-up
    assert train[4]["lr"] > train[3]["lr"] and train[6]["lr"] > train[5]["lr"]  # a one-cycle per phase
    assert any(p.name.startswith("events.out.tfevents") for p in (workdir / "tensorboard").iterdir())

    results = json.loads((workdir / "eval.json").read_text())
    assert results["step"] == 8 and results["num_frames"] == cfg.eval_frames
    assert {"ap/bev@0.7/moderate", "ap/3d@0.7/moderate", "coverage_2sigma/mean"} <= set(results)
    assert [r["step"] for r in records if r["split"] == "val"] == [4, 8]  # eval_every=4 and the end

    model = checkpoint.load_model(workdir / "model")
    assert model.cfg == cfg.model
    mngr = checkpoint.manager(workdir / "checkpoints", cfg.checkpoint_every)
    meta = checkpoint.metadata(mngr, 8)
    mngr.close()
    assert meta["stream_position"] == 8 * cfg.batch_size and meta["phase"] == "aleatoric"


@pytest.mark.slow
def test_a_run_resumed_mid_phase_ends_where_the_uninterrupted_run_ends(uninterrupted, tmp_path):
    """Everything after step 2 removed (mid ``rpn``: the optimiser state comes back from
    the checkpoint), then the same call again."""
    workdir = tmp_path / "resumed"
    shutil.copytree(uninterrupted, workdir)
    for step in (4, 6, 8):
        shutil.rmtree(workdir / "checkpoints" / str(step))
    shutil.rmtree(workdir / "model")
    (workdir / "eval.json").unlink()
    train_and_evaluate(train_config.load(TINY, KEEP), workdir)
    _assert_same_run(workdir, uninterrupted)


@pytest.mark.slow
def test_killed_command_line_run_resumes_to_the_uninterrupted_result(uninterrupted, tmp_path):
    workdir = tmp_path / "killed"
    log = (tmp_path / "killed.log").open("w")
    command = [sys.executable, "-m", "train", "--config", str(TINY), "--workdir", str(workdir)]  # keeps 3
    proc = subprocess.Popen(command, cwd=ROOT, stdout=log, stderr=log)
    first = workdir / "checkpoints" / "2"  # appears (renamed from a temporary directory) once complete
    deadline = time.monotonic() + TIMEOUT
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    log.close()
    assert proc.returncode == -signal.SIGKILL, (tmp_path / "killed.log").read_text()[-3000:]
    assert first.exists() and not (workdir / "eval.json").exists()
    steps = [int(p.name) for p in (workdir / "checkpoints").iterdir() if p.name.isdigit()]
    assert max(steps) < 8  # killed mid-run

    train_and_evaluate(train_config.load(TINY), workdir)
    _assert_same_run(workdir, uninterrupted)
    assert sorted(int(p.name) for p in (workdir / "checkpoints").iterdir()) == [4, 6, 8]  # the newest 3


def _truncate_largest(directory: pathlib.Path) -> pathlib.Path:
    victim = max((p for p in directory.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    return victim


@pytest.mark.slow
def test_an_unreadable_checkpoint_is_skipped_and_the_run_resumes_from_the_one_before(uninterrupted, tmp_path):
    """The newest checkpoint's largest file cut in half (it was a 148-line tensorstore
    traceback): a warning names the step, it is moved aside, and the run resumes from
    step 6 to the uninterrupted result. A shipped model cut alike is a one-line error."""
    workdir = tmp_path / "corrupt"
    shutil.copytree(uninterrupted, workdir)
    shutil.rmtree(workdir / "model")
    (workdir / "eval.json").unlink()
    _truncate_largest(workdir / "checkpoints" / "8")
    with pytest.warns(UserWarning, match=r"checkpoints/8: unreadable .*; skipped, moved to .*checkpoints/8\.corrupt"):
        train_and_evaluate(train_config.load(TINY, KEEP), workdir)
    _assert_same_run(workdir, uninterrupted)
    assert (workdir / "checkpoints" / "8.corrupt").is_dir()

    model = tmp_path / "model"
    shutil.copytree(uninterrupted / "model", model)
    _truncate_largest(model / "params")
    with pytest.raises(checkpoint.CorruptCheckpointError, match=r"model/params: unreadable \(Exception: [^\n]*\)$"):
        checkpoint.load_model(model)  # one line (the spec cut: tests/test_checkpoint.py)


@pytest.mark.slow
def test_resuming_under_another_configuration_is_an_error(uninterrupted):
    cfg = train_config.load(TINY, ["model.rcnn.aleatoric_fc=8"])
    with pytest.raises(checkpoint.CheckpointError, match=r"checkpoints/8: the checkpoint does not match the config"):
        train_and_evaluate(cfg, uninterrupted)
    cfg = train_config.load(TINY, ["learning_rate=0.001", "eval_frames=2"])
    with pytest.raises(checkpoint.CheckpointError, match=r"another configuration \(differs in learning_rate\)"):
        train_and_evaluate(cfg, uninterrupted)


@pytest.mark.slow
def test_a_non_finite_loss_stops_the_run_naming_the_step_and_frames_and_keeps_the_last_checkpoint(tmp_path,
                                                                                                 monkeypatch):
    """The third step's loss made NaN (as a frame of NaN intensities used to make it):
    the run stops there with ``TrainingError``, logs and saves nothing of that step, and
    the checkpoint of step 2 restores; the command line says so in one line."""
    original = step_lib.make_train_step

    def poisoned(*args):
        step, calls = original(*args), []

        def run(state, batch, key):
            state, metrics = step(state, batch, key)
            calls.append(1)
            return state, {**metrics, "loss": metrics["loss"] * np.nan} if len(calls) == 3 else metrics
        return run

    monkeypatch.setattr(step_lib, "make_train_step", poisoned)
    with pytest.raises(TrainingError, match=r"step 3: non-finite \{'loss': nan\} on the simulated frames \[\d+, \d+\]; "
                                            r"the last checkpoint, step 2 in .*checkpoints, is intact"):
        train_and_evaluate(train_config.load(TINY), tmp_path)
    assert [int(p.name) for p in (tmp_path / "checkpoints").iterdir() if p.name.isdigit()] == [2]
    assert [r["step"] for r in read_records(tmp_path / "metrics.jsonl")] == [1, 2]
    mngr = checkpoint.manager(tmp_path / "checkpoints", 2)
    assert checkpoint.metadata(mngr, 2)["step"] == 2
    mngr.close()


@pytest.mark.slow
def test_stage1_from_trains_stage_2_on_a_trained_models_frozen_stage_1(uninterrupted, tmp_path, capsys):
    cfg = train_config.load(TINY, ["rpn_epochs=0", f"stage1_from={uninterrupted / 'model'}"])
    train_and_evaluate(cfg, tmp_path / "stage2")
    trained = nnx.state(checkpoint.load_model(uninterrupted / "model"))
    new = nnx.state(checkpoint.load_model(tmp_path / "stage2" / "model"))
    for x, y in zip(jax.tree.leaves(new["rpn"]), jax.tree.leaves(trained["rpn"])):
        np.testing.assert_array_equal(x, y)  # stage 1 as trained, and frozen
    assert not all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(new["rcnn"]), jax.tree.leaves(trained["rcnn"])))
    train = [r for r in read_records(tmp_path / "stage2" / "metrics.jsonl") if r["split"] == "train"]
    assert [r["phase"] for r in train] == ["rcnn"] * 2 + ["aleatoric"] * 2
    for name in ("fc1", "fc2", "fc3", "cls", "reg"):  # the head's firing fractions are logged
        assert all(0.0 <= r[f"active_{name}"] <= 1.0 for r in train)
    # A model whose stage 1 is built otherwise: one line naming the field, before any work.
    with pytest.raises(SystemExit) as exit_info:
        main(["--config", str(TINY), "--workdir", str(tmp_path / "other"), "--set", "rpn_epochs=0",
              f"stage1_from={ROOT / 'checkpoints' / 'cpu'}"])
    assert exit_info.value.code == 1 and "its detector's backbone differs" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["--config", str(TINY), "--workdir", str(tmp_path / "other"), "--set", f"stage1_from={tmp_path / 'nowhere'}"])
    assert exit_info.value.code == 1 and "nowhere: no such model directory" in capsys.readouterr().err
    assert not (tmp_path / "other").exists()


def test_bad_configurations_give_clear_errors(capsys, tmp_path):
    with pytest.raises(ConfigError, match=r"TrainConfig has no field 'batchsize'"):
        train_config.load(TINY, ["batchsize=4"])
    with pytest.raises(ConfigError, match=r"override batch_size: expected int, got 'four'"):
        train_config.load(TINY, ["batch_size=four"])
    with pytest.raises(ConfigError, match=r"TrainConfig.data.num_points=256: must equal model.num_points=512"):
        train_config.load(TINY, ["model.num_points=512"])
    with pytest.raises(ConfigError, match=r"DataConfig.max_boxes=0: must be positive"):
        train_config.load(TINY, ["data.max_boxes=0"])
    with pytest.raises(ConfigError, match="nowhere.py: configuration file not found"):
        train_config.load(ROOT / "configs" / "train" / "nowhere.py")
    with pytest.raises(SystemExit) as exit_info:
        main(["--config", str(TINY), "--workdir", "unused", "--set", "data.sim.lidar.chanels=16"])
    assert exit_info.value.code == 2
    assert "LidarConfig has no field 'chanels'" in capsys.readouterr().err
    # A workdir that is a file, a data root that does not exist: one line, before any work, and no workdir left.
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit) as exit_info:
        main(["--config", str(TINY), "--workdir", str(tmp_path / "file")])
    assert exit_info.value.code == 1 and "--workdir" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["--config", str(TINY), "--workdir", str(tmp_path / "run"), "--set", "data.source=kitti",
              f"data.root={tmp_path / 'nowhere'}"])
    assert exit_info.value.code == 1 and "nowhere/velodyne: no such directory" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    detector = train_config.load(ROOT / "configs" / "detector" / "tiny.py")  # a bare DetectorConfig is wrapped
    assert detector.data.num_points == detector.model.num_points == 256


def test_to_json_writes_strict_json_with_null_for_nan_at_any_depth():
    text = to_json({"a": float("nan"), "cars": [{"score": float("nan"), "iou": 0.5}, {"score": float("inf")}]})
    parse_strictly = json.JSONDecoder(parse_constant=lambda name: pytest.fail(f"{name} in {text}"))
    assert parse_strictly.decode(text) == {"a": None, "cars": [{"score": None, "iou": 0.5}, {"score": None}]}
