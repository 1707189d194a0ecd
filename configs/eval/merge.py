"""The merge sets (``python -m eval --config configs/eval/merge.py``): the traffic of t1-t4
(``default.py``) on the straight road whose rightmost lane, an on-ramp the ego starts on
alone, ends in a 30 m taper 30-60 m ahead (``ScenarioConfig.family="merge"``,
``jaxav.sim.roads.merge``), named m1-m4; the goal in the next lane 30-60 m ahead as on
the highway, so the ego must merge into that lane's traffic before the ramp ends. The
three planners with the perception surrogate on 256 episodes per set, as the sweep's
Table I (``sweep.py``)."""

import dataclasses
import pathlib

from jaxav.closed_loop.sweep import ScenarioSet
from jaxav.config import load_config

SWEEP = pathlib.Path(__file__).resolve().parent / "sweep.py"


def get_config():
    cfg = load_config(SWEEP)
    sets = tuple(ScenarioSet("m" + s.name[1:], dataclasses.replace(s.scenario, family="merge")) for s in cfg.sets)
    return dataclasses.replace(cfg, sets=sets, episodes=256, p_safe_sweep=(), p_safe_set="")
