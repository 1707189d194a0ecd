"""The large sweep (``python -m eval --config configs/eval/sweep.py``): the three planners
on 4 x 1024 = 4096 closed-loop episodes each with the perception surrogate fitted to
the shipped detector, and PU-RRT at four values of p_safe on 1024 episodes of t3."""

import dataclasses
import pathlib

from jaxav.config import load_config

DEFAULT = pathlib.Path(__file__).resolve().parent / "default.py"


def get_config():
    cfg = load_config(DEFAULT)
    loop = dataclasses.replace(cfg.loop, perception=dataclasses.replace(cfg.loop.perception, mode="surrogate"))
    return dataclasses.replace(cfg, loop=loop, episodes=1024, chunk=64, p_safe_sweep=(0.9, 0.95, 0.99, 0.999),
                               p_safe_set="t3")
