"""``make_rollout`` over a two-device mesh (``shard_map``) gives the episodes of one
device. The rollouts run in a subprocess with two forced host devices; it writes both
results to an ``.npz`` that this process compares."""

import os
import pathlib
import subprocess
import sys
import textwrap

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
TIMEOUT = 600  # s

SCRIPT = textwrap.dedent("""
    import sys

    import jax
    import numpy as np

    from jaxav.closed_loop.rollout import ClosedLoopConfig, make_rollout
    from jaxav.closed_loop.perceive import PerceptionConfig, make_perceive
    from jaxav.planning.config import PlannerConfig
    from jaxav.sim.env import EnvConfig
    from jaxav.sim.scenario import sample

    assert len(jax.devices()) == 2, jax.devices()
    cfg = ClosedLoopConfig(env=EnvConfig(max_steps=20), perception=PerceptionConfig(mode="ground_truth"),
                           planner=PlannerConfig(max_iterations=40, max_nodes=800), replan_every=10)
    perceive = make_perceive(cfg.perception)
    k_scene, k_episode = jax.random.split(jax.random.key(0))
    scenarios = jax.vmap(lambda k: sample(k, cfg.env.scenario))(jax.random.split(k_scene, 4))
    keys = jax.random.split(k_episode, 4)
    out = {}
    for name, devices in (("mesh", jax.devices()), ("single", jax.devices()[:1])):
        episodes = make_rollout(cfg, perceive, devices=devices)(keys, scenarios)
        for path, leaf in jax.tree_util.tree_flatten_with_path(episodes)[0]:
            out[name + jax.tree_util.keystr(path)] = np.asarray(leaf)
    np.savez(sys.argv[1], **out)
""")


def test_two_device_mesh_matches_one_device(tmp_path):
    out = tmp_path / "episodes.npz"
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], env=env, cwd=ROOT, capture_output=True,
                          text=True, timeout=TIMEOUT)
    assert done.returncode == 0, done.stderr[-3000:]
    with np.load(out) as data:
        mesh = {k[len("mesh"):]: data[k] for k in data.files if k.startswith("mesh")}
        single = {k[len("single"):]: data[k] for k in data.files if k.startswith("single")}
    assert mesh.keys() == single.keys() and mesh[".status"].shape[0] == 4
    for name in (".status", ".collided", ".reached"):
        np.testing.assert_array_equal(mesh[name], single[name], err_msg=name)
    for name in mesh:
        np.testing.assert_allclose(mesh[name], single[name], atol=1e-5, rtol=1e-5, err_msg=name)
