"""Several processes as one run (``jaxav.multihost``): the environment that names the
processes is checked; ``CONFIG`` and ``run_two_processes`` start the main job as two
local processes (loopback, one CPU device each, one global mesh), for the test in
``tests/test_main.py`` that runs them on the output of a one-process run stopped after
its first chunk (there, after the main job's test, its one-process run reuses that
test's compiled rollout)."""

import os
import pathlib
import socket
import subprocess
import sys

import pytest

from jaxav import multihost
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
