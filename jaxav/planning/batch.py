"""Batches of plans: one problem at a time, or ``slots`` problems in lock-step that are
refilled from the batch as they finish.

A lock-step batch (problems vmapped together, their loops running while any member's
runs: ``steer.any_in_batch``) evaluates every member for as many tree iterations as its
longest one needs, and problems need from one to ``max_iterations`` iterations: all 64
benchmark problems in lock-step evaluate 0.23 useful tree iterations per iteration run
(``python -m eval.bench planner``, ``useful_fraction``). Here the batch is a queue: each
of the ``slots`` lanes of the lock-step holds one problem's ``pu_rrt.Growth``; after every
iteration the problems that stopped ``growing`` are written back to the batch and the
slots take the next problems in order. Only the queue's tail, when fewer problems than
slots are left, still runs slots idle. Each problem goes through the same
``pu_rrt.grow_step`` calls as alone, so the results are those of planning it alone.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from jaxav.planning.config import PlannerConfig
from jaxav.planning.pu_rrt import finish, grow_step, growing, make_planner, start_growth
from jaxav.planning.types import PlanResult, Problem

SLOT_AXIS = "slots"  # the vmapped axis of the lock-step (``steer.any_in_batch``)


def make_batch_planner(cfg: PlannerConfig, slots: int = 1) -> Callable[[jax.Array, Problem], PlanResult]:
    """``plan_batch(keys [B], problems [B]) -> PlanResult [B]``, each result equal to
    planning its problem alone. ``slots=1``: a sequential map (``lax.map``), the fastest on
    a CPU; ``slots > 1``: that many problems in lock-step, refilled from the batch in
    order as they finish (module docstring), the form that fills an accelerator. A slot with
    no problem left keeps stepping its last one, stopped, while others run; those idle
    iterations count in that problem's ``PlanStats`` work counters."""
    if slots < 1:
        raise ValueError(f"slots={slots} must be at least 1")
    if slots == 1:
        plan = make_planner(cfg)
        return lambda keys, problems: jax.lax.map(lambda args: plan(*args), (keys, problems))
    step = jax.vmap(lambda growth: grow_step(growth, cfg, SLOT_AXIS), axis_name=SLOT_AXIS)
    still_growing = jax.vmap(lambda growth: growing(growth, cfg))

    def plan_batch(keys: jax.Array, problems: Problem) -> PlanResult:
        size = keys.shape[0]
        width = min(slots, size)
        queue = jax.vmap(lambda key, problem: start_growth(key, problem, cfg))(keys, problems)  # [B]

        def write_back(queue, owner, live, where):
            return jax.tree.map(lambda q, x: q.at[jnp.where(where, owner, size)].set(x, mode="drop"), queue, live)

        def stopped(index, live):
            return ~still_growing(live) & (index < size)  # [S] slots whose problem stopped

        def refill(carry, done):
            index, owner, live, queue, taken = carry
            queue = write_back(queue, owner, live, done)
            following = taken + jnp.cumsum(done) - 1  # the queue position each done slot takes
            loaded = done & (following < size)
            index = jnp.where(done, jnp.where(loaded, following, size), index)
            owner = jnp.where(loaded, following, owner)
            fresh = jax.tree.map(lambda q: q[owner], queue)
            live = jax.tree.map(lambda new, old: jnp.where(loaded.reshape((-1,) + (1,) * (new.ndim - 1)), new, old),
                                fresh, live)
            return index, owner, live, queue, taken + jnp.sum(done)

        def iteration(carry):
            index, owner, live, queue, taken = carry
            live = step(live)
            done = stopped(index, live)
            carry = (index, owner, live, queue, taken)
            return jax.lax.cond(jnp.any(done), lambda c: refill(c, done), lambda c: c, carry)  # mostly no refill

        first, live = jnp.arange(width), jax.tree.map(lambda q: q[:width], queue)
        init = refill((first, first, live, queue, jnp.asarray(width)), stopped(first, live))
        _, owner, live, queue, _ = jax.lax.while_loop(lambda c: jnp.any(c[0] < size), iteration, init)
        # A slot left without a problem stepped its last one, stopped, until the batch was
        # done: those idle iterations are in that problem's work counters.
        queue = write_back(queue, owner, live, jnp.ones(width, bool))
        return jax.vmap(lambda growth: finish(growth, cfg))(queue)

    return plan_batch
