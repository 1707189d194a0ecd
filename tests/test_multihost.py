"""Several processes as one run (``jaxav.multihost``): the main job on the tiny
configuration's first planner and set, started as two local processes (loopback, one
CPU device each, one global mesh) on the output of a run stopped after its first chunk,
computes the missing chunk only, to the episodes of the one-process run, and writes its
tables; and the environment that names the processes is checked."""

import os
import pathlib
import shutil
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from eval.__main__ import main
from jaxav import multihost
from jaxav.closed_loop import rollout
from jaxav.config import ConfigError

ROOT = pathlib.Path(__file__).resolve().parents[1]
TIMEOUT = 600  # s
# The tiny configuration's PU-RRT on its first set, 4 episodes in 2 chunks: one compilation per process.
CONFIG = f"""
import dataclasses
from jaxav.config import load_config


def get_config():
    cfg = load_config({str(ROOT / "configs" / "eval" / "tiny.py")!r})
    return dataclasses.replace(cfg, planners=cfg.planners[:1], sets=cfg.sets[:1], episodes=4, chunk=2,
                               p_safe_sweep=())
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_two_processes(config: pathlib.Path, out: pathlib.Path) -> None:
    """``python -m eval`` on ``config`` as processes 0 and 1 of one run."""
    port = free_port()
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
           "JAX_NUM_PROCESSES": "2"}
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f)
    procs = [subprocess.Popen([sys.executable, "-m", "eval", "--config", str(config), "--out", str(out)],
                              env={**env, "JAX_PROCESS_ID": str(i)}, cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    try:
        done = [p.communicate(timeout=TIMEOUT) for p in procs]
    finally:
        for p in procs:
            p.kill()
    for i, (p, (_, err)) in enumerate(zip(procs, done)):
        assert p.returncode == 0, f"process {i}: {err[-3000:]}"
    assert "| set | planner |" in done[0][0] and "| set |" not in done[1][0]  # process 0 reports, 1 does not


@pytest.mark.slow
def test_two_processes_restarted_compute_only_the_missing_chunk_to_the_one_process_episodes_and_tables(tmp_path,
                                                                                                    capsys):
    one, two, config = tmp_path / "one", tmp_path / "two", tmp_path / "config.py"
    config.write_text(CONFIG)
    assert main(["--config", str(config), "--out", str(one)]) == 0
    capsys.readouterr()
    chunks = sorted(p.name for p in (one / "chunks").glob("*.npz"))
    assert len(chunks) == 2
    # A two-process run stopped after its first chunk: the chunk's name does not depend on the number of processes
    # (the names below are the one-process run's), so the restart finds it, process 0 hands it to process 1
    # (broadcast_from_main), and both compute the second over the global mesh.
    (two / "chunks").mkdir(parents=True)
    kept = two / "chunks" / chunks[0]
    shutil.copy2(one / "chunks" / chunks[0], kept)
    kept_mtime = kept.stat().st_mtime_ns
    run_two_processes(config, two)
    assert sorted(p.name for p in (two / "chunks").glob("*.npz")) == chunks
    assert kept.stat().st_mtime_ns == kept_mtime  # not computed again
    assert (two / "table.md").read_text() == (one / "table.md").read_text()
    computed, single = (rollout.load_episodes(out / "chunks" / chunks[1])[0] for out in (two, one))
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(computed), jax.tree.leaves(single)):
        np.testing.assert_allclose(a, b, atol=1e-5, rtol=1e-5, err_msg=f"{chunks[1]}{jax.tree_util.keystr(path)}")


@pytest.mark.parametrize("environ, message", [
    ({"JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "0"}, "JAX_COORDINATOR_ADDRESS not set"),
    ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "two", "JAX_PROCESS_ID": "0"},
     "JAX_NUM_PROCESSES='two' is not an integer"),
    ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "2"},
     "JAX_PROCESS_ID=2 with JAX_NUM_PROCESSES=2"),
])
def test_an_incomplete_or_wrong_process_environment_is_a_config_error_naming_it(environ, message):
    with pytest.raises(ConfigError, match=message):
        multihost.initialize_from_env(environ)


def test_without_the_environment_a_run_is_one_process():
    assert multihost.initialize_from_env({}) == 1
    assert multihost.initialize_from_env({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "1",
                                          "JAX_PROCESS_ID": "0"}) == 1
    assert multihost.is_main()
