"""``predict`` of the shipped detector against its outputs before the kernels were made
fast (issue 16: farthest point sampling by max-then-index, the two-level three nearest
neighbours, the polygon clipping's selects): two simulated validation frames of
``checkpoints/cpu``'s own data, T = 6 passes, recorded by this file's ``--write`` at commit
114dad7 (the implementation before) into ``data/predict_reference.npz``.

The kernels compute the same values (each is tested against its NumPy oracle); what this
adds is the whole function on trained weights, where a kernel that picked another
neighbour or sample would move boxes and scores. Run ``python
tests/perception/test_predict_reference.py --write`` only at an implementation you
trust, and say so in the commit."""

import pathlib
import sys

import jax
import numpy as np
import pytest

from jaxav import checkpoint
from jaxav.data import dataset
from jaxav.perception.model import predict
from train.config import TrainConfig

ROOT = pathlib.Path(__file__).resolve().parents[2]
REFERENCE = pathlib.Path(__file__).with_name("data") / "predict_reference.npz"
FIELDS = ("box", "score", "epistemic", "aleatoric", "entropy", "mutual_info", "roi", "valid")


def _detections() -> dict[str, np.ndarray]:
    model_dir = ROOT / "checkpoints" / "cpu"
    model = checkpoint.load_model(model_dir)
    record = checkpoint.load_model_record(model_dir)
    data = checkpoint.config_from_dict(TrainConfig, record["info"]["train_config"]).data
    batch = dataset.eval_batch(dataset.make_source(data, "val"), data, 2, 0, 0)
    det = predict(model, batch.points, batch.point_valid, jax.random.key(0), num_samples=6)
    return {name: np.asarray(getattr(det, name)) for name in FIELDS}


@pytest.mark.slow
def test_predict_matches_the_implementation_before_the_fast_kernels():
    want = np.load(REFERENCE)
    got = _detections()
    np.testing.assert_array_equal(got["valid"], want["valid"])
    assert want["valid"].sum() >= 4  # enough detections to judge
    valid = want["valid"]
    for name in FIELDS[:-1]:
        np.testing.assert_allclose(got[name][valid], want[name][valid], rtol=1e-4, atol=1e-5, err_msg=name)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/perception/test_predict_reference.py --write")
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez(REFERENCE, **_detections())
    print(f"wrote {REFERENCE}")
