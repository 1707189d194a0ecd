"""One run over several processes (hosts), with JAX's distributed runtime.

A run of ``N`` processes is the same command started ``N`` times, each told the
coordinator's address, the number of processes and its own index by the environment
(``ENVIRONMENT``, the names JAX's own ``JAX_COORDINATOR_ADDRESS`` follows; a scheduler
sets them, e.g. under SLURM ``JAX_NUM_PROCESSES=$SLURM_NTASKS``,
``JAX_PROCESS_ID=$SLURM_PROCID`` and the first node's address). ``initialize_from_env``
joins them (``jax.distributed.initialize``); then ``jax.devices()`` is every process's
devices, one global mesh, and a computation over it runs each process's part on its own
devices. ``across_processes`` wraps such a jitted computation so that it takes and
returns whole arrays on every process: the inputs, which every process holds whole (the
same seeds give the same scenarios everywhere), become global arrays
(``jax.make_array_from_callback``, each process placing its own shards), the outputs
are gathered to every process (``multihost_utils.process_allgather``). ``is_main`` is
process 0, the one that writes the run's files; ``broadcast_from_main`` hands process
0's values to all (what it read back from disk, so that every process takes the same
branch). With no such variable set, a run is one process and nothing here does anything.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping

import jax
import numpy as np
from jax.experimental import multihost_utils

from jaxav.config import ConfigError

ENVIRONMENT = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


def initialize_from_env(environ: Mapping[str, str] | None = None) -> int:
    """Joins the processes of a run when ``environ`` (default ``os.environ``) names them
    (``ENVIRONMENT``: all three or none) and returns their number (1 when none is set).
    Call it before anything touches a JAX device. Raises ``ConfigError`` naming the
    variable and its value when they are incomplete or not a process count and index."""
    environ = os.environ if environ is None else environ
    named = {k: environ[k] for k in ENVIRONMENT if environ.get(k, "").strip()}
    if not named:
        return 1
    missing = [k for k in ENVIRONMENT if k not in named]
    if missing:
        raise ConfigError(f"environment: {', '.join(missing)} not set, but {', '.join(named)} is: "
                          f"a run over several processes needs all of {', '.join(ENVIRONMENT)}")
    counts = {}
    for name in ENVIRONMENT[1:]:
        try:
            counts[name] = int(named[name])
        except ValueError:
            raise ConfigError(f"environment: {name}={named[name]!r} is not an integer") from None
    processes, index = counts["JAX_NUM_PROCESSES"], counts["JAX_PROCESS_ID"]
    if processes < 1 or not 0 <= index < processes:
        raise ConfigError(f"environment: JAX_PROCESS_ID={index} with JAX_NUM_PROCESSES={processes}: "
                          "the count must be positive and the index in [0, count)")
    if processes > 1:
        jax.distributed.initialize(named["JAX_COORDINATOR_ADDRESS"], num_processes=processes, process_id=index)
    return processes


def is_main() -> bool:
    """Whether this is process 0 (the only process of a one-process run)."""
    return jax.process_index() == 0


def spans_processes(devices) -> bool:
    """Whether ``devices`` belong to more than this process."""
    return any(d.process_index != jax.process_index() for d in devices)


def across_processes(fn: Callable, sharding: jax.sharding.Sharding) -> Callable:
    """``fn`` (jitted, its arguments and outputs split by ``sharding`` over the devices of
    several processes) as a function of whole host arrays on every process, returning
    whole NumPy arrays on every process (module docstring)."""
    def to_global(x):
        x = np.asarray(x) if not isinstance(x, jax.Array) else x
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    def run(*args):
        return multihost_utils.process_allgather(fn(*jax.tree.map(to_global, args)), tiled=True)

    return run


def broadcast_from_main(tree):
    """Process 0's ``tree`` on every process (``tree`` itself in a one-process run); the
    others pass a tree of the same structure, shapes and dtypes (any values). Across
    processes float64 arrives as float32 (JAX without x64)."""
    if jax.process_count() == 1:
        return tree
    return multihost_utils.broadcast_one_to_all(tree)
