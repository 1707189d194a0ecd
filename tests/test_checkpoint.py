"""The checkpoint module: configurations as JSON, training checkpoints through the
orbax CheckpointManager (periodic saves, max_to_keep, atomicity, structure checks) and
the shipped-model round trip."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
import pytest
from flax import nnx

from jaxav import checkpoint
from jaxav.config import load_config
from jaxav.perception.model import DetectorConfig, PointRCNN, predict

TINY = pathlib.Path(__file__).resolve().parents[1] / "configs" / "detector" / "tiny.py"


class Small(nnx.Module):
    def __init__(self, width: int, rngs: nnx.Rngs):
        self.a = nnx.Linear(3, width, rngs=rngs)
        self.b = nnx.List([nnx.Linear(width, 2, rngs=rngs)])


def _state(width: int = 4, seed: int = 0) -> dict:
    params = nnx.state(Small(width, nnx.Rngs(seed)))
    opt_state = optax.adamw(optax.cosine_onecycle_schedule(10, 1e-3)).init(params)
    return {"params": params, "opt_state": opt_state}


def _random_model(cfg: DetectorConfig, seed: int) -> PointRCNN:
    """A PointRCNN with random parameters drawn on the host (no initialisation compile)."""
    graphdef, abstract = nnx.split(nnx.eval_shape(lambda: PointRCNN(cfg, rngs=nnx.Rngs(0))))
    rng = np.random.default_rng(seed)
    params = jax.tree.map(lambda s: jnp.asarray(rng.normal(0.0, 0.2, s.shape), s.dtype), abstract)
    return nnx.merge(graphdef, params)


def _equal(a, b) -> bool:
    same_tree = jax.tree.structure(a) == jax.tree.structure(b)
    return same_tree and all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_config_round_trips_through_json():
    cfg = load_config(TINY)
    data = checkpoint.config_to_dict(cfg)
    json.dumps(data)
    again = checkpoint.config_from_dict(DetectorConfig, data)
    assert again == cfg and hash(again) == hash(cfg)
    with pytest.raises(checkpoint.CheckpointError, match=r"model.json: config.rcnn: RCNNConfig has no field 'widht'"):
        checkpoint.config_from_dict(DetectorConfig, {"rcnn": {"widht": 3}}, "model.json: config")


def test_manager_saves_periodically_keeps_the_last_and_restores(tmp_path):
    mngr = checkpoint.manager(tmp_path / "ckpt", save_every=2, max_to_keep=3)
    states = {}
    for step in range(1, 10):
        states[step] = _state(seed=step)
        saved = checkpoint.save(mngr, step, states[step], {"step": step, "position": 4 * step})
        assert saved == (step % 2 == 0)
    checkpoint.save(mngr, 9, states[9], {"step": 9, "position": 36}, force=True)
    mngr.wait_until_finished()
    assert mngr.all_steps() == [6, 8, 9] and checkpoint.latest_step(mngr) == 9
    mngr.close()

    mngr = checkpoint.manager(tmp_path / "ckpt", save_every=2)
    target = jax.eval_shape(lambda: _state())
    state, meta = checkpoint.restore(mngr, 6, target)
    assert meta == {"step": 6, "position": 24}
    assert _equal(state, states[6]) and isinstance(state["params"], nnx.State)
    with pytest.raises(checkpoint.CheckpointError, match=r"ckpt/5: no such checkpoint \(steps: \[6, 8, 9\]\)"):
        checkpoint.restore(mngr, 5, target)
    mngr.close()


FULL_DISK = ValueError('RESOURCE_EXHAUSTED: Error writing local file "x": Failed to write 93394 bytes to file 5: '
                       "No space left on device [os_error_code='28']")  # what tensorstore raised on a full tmpfs


def _full_disk(*args, **kwargs):
    raise FULL_DISK


def test_a_failed_save_is_a_checkpoint_error_and_the_steps_before_it_restore(tmp_path, monkeypatch):
    mngr = checkpoint.manager(tmp_path / "ckpt", save_every=2)
    checkpoint.save(mngr, 2, _state(seed=2), {"step": 2})
    mngr.wait_until_finished()
    monkeypatch.setattr(ocp.CheckpointManager, "save", _full_disk)
    with pytest.raises(checkpoint.CheckpointError, match=r"ckpt/4: could not be written \(ValueError: .*No space left "
                                                         r"on device.*\); the checkpoints before it are intact"):
        checkpoint.save(mngr, 4, _state(seed=4), {"step": 4})
    monkeypatch.setattr(ocp.CheckpointManager, "wait_until_finished", _full_disk)
    with pytest.raises(checkpoint.CheckpointError, match=r"ckpt: could not be written .*No space left on device"):
        checkpoint.finish(mngr)
    monkeypatch.undo()
    mngr = checkpoint.manager(tmp_path / "ckpt", save_every=2)
    state, meta = checkpoint.restore(mngr, 2, jax.eval_shape(lambda: _state()))
    assert meta == {"step": 2} and _equal(state, _state(seed=2)) and mngr.all_steps() == [2]
    checkpoint.finish(mngr)


def test_an_unfinished_save_is_ignored_and_cleaned_up(tmp_path):
    """Orbax writes ``<step>.orbax-checkpoint-tmp`` and renames it when complete; what a
    killed save leaves behind is never a step, and the next manager removes it (before
    its first save)."""
    mngr = checkpoint.manager(tmp_path, save_every=1)
    checkpoint.save(mngr, 3, _state(), {})
    mngr.wait_until_finished()
    mngr.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["3"]
    torn = tmp_path / "5.orbax-checkpoint-tmp"
    (torn / "state").mkdir(parents=True)
    mngr = checkpoint.manager(tmp_path, save_every=1)
    assert checkpoint.latest_step(mngr) == 3 and mngr.all_steps() == [3]
    checkpoint.save(mngr, 4, _state(), {})
    mngr.wait_until_finished()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["3", "4"]
    mngr.close()


def test_restoring_into_another_structure_names_the_path_and_the_entry(tmp_path):
    mngr = checkpoint.manager(tmp_path / "run", save_every=1)
    checkpoint.save(mngr, 1, _state(width=4), {})
    mngr.wait_until_finished()
    target = jax.eval_shape(lambda: _state(width=5))
    with pytest.raises(checkpoint.CheckpointError) as info:
        checkpoint.restore(mngr, 1, target)
    message = str(info.value)
    assert f"{tmp_path / 'run' / '1'}: the checkpoint does not match the configuration" in message
    assert "a.kernel.value has shape (3, 4) float32 in the checkpoint but (3, 5) float32 in the target" in message
    missing = {"params": target["params"]}
    with pytest.raises(checkpoint.CheckpointError, match="opt_state.0.count is in the checkpoint but not in the"):
        checkpoint.restore(mngr, 1, missing)
    mngr.close()


@pytest.mark.slow
def test_save_model_load_model_gives_identical_predictions(tmp_path):
    cfg = load_config(TINY)
    model = _random_model(cfg, 3)
    checkpoint.save_model(tmp_path / "model", model, cfg, info={"steps": 7})
    with pytest.raises(checkpoint.CheckpointError, match="already exists"):
        checkpoint.save_model(tmp_path / "model", model, cfg)
    loaded = checkpoint.load_model(tmp_path / "model")
    assert isinstance(loaded, PointRCNN) and loaded.cfg == cfg
    assert _equal(nnx.state(loaded), nnx.state(model))
    assert checkpoint.load_model_record(tmp_path / "model")["info"] == {"steps": 7}

    rng = np.random.default_rng(0)
    points = jnp.asarray(rng.uniform([0, -20, -2, 0], [40, 20, 1, 1], (2, cfg.num_points, 4)), jnp.float32)
    valid = jnp.ones(points.shape[:2], bool)
    a = predict(model, points, valid, jax.random.key(1), num_samples=cfg.num_samples)
    b = predict(loaded, points, valid, jax.random.key(1), num_samples=cfg.num_samples)
    assert _equal(a, b)


def test_load_model_errors_name_the_path_and_the_problem(tmp_path, monkeypatch):
    with pytest.raises(checkpoint.CheckpointError, match=f"{tmp_path / 'nowhere'}: no such model directory"):
        checkpoint.load_model(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(checkpoint.CheckpointError, match="model.json: missing"):
        checkpoint.load_model(tmp_path / "empty")

    cfg = load_config(TINY)
    checkpoint.save_model(tmp_path / "m", _random_model(cfg, 0), cfg)
    record_path = tmp_path / "m" / "model.json"
    record = json.loads(record_path.read_text())
    record["config"]["rcnn"]["aleatoric_fc"] = 8  # a config the stored parameters do not fit
    record_path.write_text(json.dumps(record))
    with pytest.raises(checkpoint.CheckpointError) as info:
        checkpoint.load_model(tmp_path / "m")
    assert f"{tmp_path / 'm' / 'params'}: the checkpoint does not match the configuration" in str(info.value)
    assert "rcnn.lambda_roi.kernel.value has shape" in str(info.value)
    # A full disk while a new model is written over it: an error, and the old model as it was.
    before = sorted((p.relative_to(tmp_path), p.read_bytes()) for p in (tmp_path / "m").rglob("*") if p.is_file())
    monkeypatch.setattr(ocp.StandardCheckpointer, "save", _full_disk)
    with pytest.raises(checkpoint.CheckpointError, match=r"m: could not be written .*; an earlier model there is"):
        checkpoint.save_model(tmp_path / "m", _random_model(cfg, 1), cfg, overwrite=True)
    monkeypatch.undo()
    assert sorted((p.relative_to(tmp_path), p.read_bytes()) for p in (tmp_path / "m").rglob("*") if p.is_file()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "m"]
    record["model"] = "os.system"
    record_path.write_text(json.dumps(record))
    with pytest.raises(checkpoint.CheckpointError, match="class 'os.system' is not in the jaxav package"):
        checkpoint.load_model(tmp_path / "m")


def test_an_unreadable_file_is_named_in_one_line_without_tensorstores_spec():
    # What orbax raises for a cut array file: its first line ends in the array's whole TensorStore spec.
    error = Exception("Encountered error while reading array index: (slice(0, 8, 1),). See full TensorStore "
                      "details: <bound method spec of TensorStore({\n  'driver': 'zarr',\n})>.")
    message = str(checkpoint._unreadable("m/params", error))
    assert message == "m/params: unreadable (Exception: Encountered error while reading array index: (slice(0, 8, 1),).)"


def test_an_evaluation_config_round_trips_through_its_json_dict():
    """Tuples of dataclasses (planners, scenario sets) come back as such (replays read
    an evaluation's results.json)."""
    from jaxav.closed_loop.sweep import EvalConfig
    from jaxav.config import load_config

    cfg = load_config("configs/eval/sweep.py")
    assert checkpoint.config_from_dict(EvalConfig, json.loads(json.dumps(checkpoint.config_to_dict(cfg)))) == cfg
