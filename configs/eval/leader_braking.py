"""PU-RRT and PU-RRT with braking leaders in its stop check
(``configs/planner/pu_rrt_leader.py``) side by side on the sweep's 4 x 1024 episodes
(``python -m eval --config configs/eval/leader_braking.py --out out/leader``), paired by
episode. With ``out/leader/chunks`` a link to the sweep's chunks the PU-RRT chunks are
the sweep's own, so only the second planner is computed."""

import dataclasses
import pathlib

from jaxav.config import load_config

CONFIGS = pathlib.Path(__file__).resolve().parents[1]


def get_config():
    cfg = load_config(CONFIGS / "eval" / "sweep.py")
    leader = load_config(CONFIGS / "planner" / "pu_rrt_leader.py")
    return dataclasses.replace(cfg, planners=(cfg.planners[0], leader), p_safe_sweep=())
