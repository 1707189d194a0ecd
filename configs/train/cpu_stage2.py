"""Stage 2 of the shipped ``cpu`` detector retrained on its trained stage 1 (issue 12):
the head that refines (``configs/detector/cpu.py``: LayerNorm, leaky ReLUs, the
refinement branch on the RoI feature too), stage 1 taken from ``checkpoints/cpu`` and
frozen, the data of ``configs/train/cpu.py``; 2 + 1 epochs of the two stage-2 phases
(800 + 400 steps of four frames)."""

import dataclasses
import pathlib

from jaxav.config import load_config

ROOT = pathlib.Path(__file__).resolve().parents[2]


def get_config():
    full = load_config(ROOT / "configs" / "train" / "cpu.py")
    return dataclasses.replace(
        full, stage1_from=str(ROOT / "checkpoints" / "cpu"), rpn_epochs=0.0, rcnn_epochs=2.0, aleatoric_epochs=1.0
    )
