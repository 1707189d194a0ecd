"""PU-RRT (IDM prediction of the other vehicles) and PU-RRT with the paper's
constant-velocity prediction (``configs/planner/pu_rrt_cv.py``) side by side on the
sweep's 4 x 1024 episodes (``python -m eval --config configs/eval/prediction.py --out
out/prediction``), paired by episode. With ``out/prediction/chunks`` a link to the
sweep's chunks the PU-RRT chunks are the sweep's own, so only the second planner is
computed."""

import dataclasses
import pathlib

from jaxav.config import load_config

CONFIGS = pathlib.Path(__file__).resolve().parents[1]


def get_config():
    cfg = load_config(CONFIGS / "eval" / "sweep.py")
    cv = load_config(CONFIGS / "planner" / "pu_rrt_cv.py")
    return dataclasses.replace(cfg, planners=(cfg.planners[0], cv), p_safe_sweep=())
