"""PU-RRT alone on the large sweep's 4 x 1024 episodes (``configs/eval/sweep.py`` without
the baselines and the p_safe runs): with ``out/.../chunks`` linked to the sweep's own,
its chunks are the sweep's PU-RRT chunks, so either run reuses the other's."""

import dataclasses
import pathlib

from jaxav.config import load_config

SWEEP = pathlib.Path(__file__).resolve().parent / "sweep.py"


def get_config():
    cfg = load_config(SWEEP)
    return dataclasses.replace(cfg, planners=cfg.planners[:1], p_safe_sweep=(), p_safe_set="")
