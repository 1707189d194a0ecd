"""Closed-loop evaluation: perception in the loop, the rollout of whole episodes
(Alg. 2) in parallel, and the paper's Table I metrics with the Monte Carlo collision
rate. Figures: ``jaxav.evaluation.plots`` (imports matplotlib)."""

from jaxav.evaluation.closed_loop import ClosedLoopConfig, Episodes, make_episode, make_rollout, track
from jaxav.evaluation.metrics import format_table, summarize, wilson_interval
from jaxav.evaluation.perception import PerceptionConfig, belief_from_detections, make_perceive, select_points
from jaxav.evaluation.sweep import EvalConfig, ScenarioSet, run

__all__ = [
    "ClosedLoopConfig", "Episodes", "EvalConfig", "PerceptionConfig", "ScenarioSet", "belief_from_detections",
    "format_table", "make_episode", "make_perceive", "make_rollout", "run", "select_points", "summarize", "track",
    "wilson_interval",
]
