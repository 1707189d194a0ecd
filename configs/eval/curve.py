"""The curved-road sets (``python -m eval --config configs/eval/curve.py``): the traffic of
t1-t4 (``default.py``) on the same road bent along a circle of radius 150-400 m, turning
left or right (``ScenarioConfig.family="curve"``, ``jaxav.sim.roads``), named c1-c4; the
three planners on 1024 episodes each with the perception surrogate, as the sweep's
Table I (``sweep.py``) for the highway."""

import dataclasses
import pathlib

from jaxav.closed_loop.sweep import ScenarioSet
from jaxav.config import load_config

SWEEP = pathlib.Path(__file__).resolve().parent / "sweep.py"


def get_config():
    cfg = load_config(SWEEP)
    sets = tuple(ScenarioSet("c" + s.name[1:], dataclasses.replace(s.scenario, family="curve")) for s in cfg.sets)
    return dataclasses.replace(cfg, sets=sets, p_safe_sweep=(), p_safe_set="")
