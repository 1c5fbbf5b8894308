"""vtjax.sharding on 4 CPU devices (XLA's --xla_force_host_platform_device_count, in a subprocess,
since the device count is fixed when the backend starts): a chunk of training and an evaluation
with the env batch split over the devices equal one device's, and seeds split over devices
equal each seed trained alone. Plus the mesh and layout rules, in process on one device.

The subprocess compiles three training programs (one device, env-sharded, seed-sharded):
about 25 minutes on 2 busy CPU cores from a cold compilation cache, 5 from a warm one: the
slow tier (`pytest tests --full`).
"""

import contextlib
import json
import os
import pathlib
import subprocess
import sys

import jax
import pytest
from jax.sharding import PartitionSpec as P

from vtjax import sharding
from vtjax._xla import CPU_XLA_FLAGS

ROOT = pathlib.Path(__file__).resolve().parents[1]

CHILD = r"""
import json, os
import vtjax, jax, jax.numpy as jnp, numpy as np
from vtjax import sharding
from vtjax.config import TrainConfig, make_config
from vtjax.train import make_train

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
assert len(jax.devices()) == 4, jax.devices()
# 4 envs (one per device), horizon 3 so episodes end and auto-reset inside the chunk, updates from
# the third iteration on (seed frames 8), 4 evaluation episodes.
agent = make_config("mp_drqv2", batch_size=4, replay_capacity=256, num_seed_frames=8)
cfg = TrainConfig(task="tactile_reach", sensors=("camera", "proprio"), agent=agent, num_envs=4, image_size=16,
                  horizon=3, chunk_steps=6, eval_episodes=4)
trainer = make_train(cfg)
key, eval_key = jax.random.key(0), jax.random.key(1)
leaves = lambda tree: [np.asarray(x) for x in jax.tree.leaves(jax.tree.map(
    lambda a: jax.random.key_data(a) if jnp.issubdtype(a.dtype, jax.dtypes.prng_key) else a, tree))]

def diff(a, b):
    worst, exact = 0.0, True
    for x, y in zip(leaves(a), leaves(b)):
        assert x.shape == y.shape, (x.shape, y.shape)
        if np.issubdtype(x.dtype, np.floating):
            worst = max(worst, float(np.max(np.abs(x - y) / (1.0 + np.abs(y)), initial=0.0)))
        else:
            exact &= bool(np.array_equal(x, y))
    return worst, exact

def run(t, k):
    ts = t.init(k)
    ts, summary = t.train_chunk(ts)
    return ts, summary, t.evaluate(ts.agent, eval_key)

one = run(trainer, key)
out = {"updates": float(one[1]["updates"])}

sharded = sharding.shard_trainer(trainer)
ts4 = sharded.init(key)
out["env_spec"] = str(ts4.env_state.reward.sharding.spec)
out["buffer_spec"] = str(ts4.buffer.frames["camera"].sharding.spec)
out["agent_spec"] = str(jax.tree.leaves(ts4.agent.params)[0].sharding.spec)
out["devices"] = len(ts4.env_state.reward.sharding.device_set)
four = run(sharded, key)
out["env_state"], out["env_exact"] = diff(four[0], one[0])
out["summary"], _ = diff(four[1], one[1])
out["evaluate"], out["eval_exact"] = diff(four[2], one[2])
out["eval_devices"] = len(four[2]["return"].sharding.device_set)

keys = jax.random.split(key, 4)
runs = sharding.shard_seeds(trainer, seeds=4)
ts_s = runs.init(keys)
out["seed_spec"] = str(ts_s.step.sharding.spec)
ts_s, summary_s = runs.train_chunk(ts_s)
eval_s = runs.evaluate(ts_s.agent, jax.random.split(eval_key, 4))
worst, exact = 0.0, True
for i in (0, 3):
    alone = run(trainer, keys[i])
    alone = (alone[0], alone[1], trainer.evaluate(alone[0].agent, jax.random.split(eval_key, 4)[i]))
    mine = jax.tree.map(lambda x: x[i], (ts_s, summary_s, eval_s))
    w, e = diff(mine, alone)
    worst, exact = max(worst, w), exact and e
out["seeds"], out["seeds_exact"] = worst, exact
print("RESULT " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def four_devices():
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count=4 {CPU_XLA_FLAGS}",
               JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "vtjax" / "jax"))
    done = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-4000:]
    line = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


@pytest.mark.slow
def test_env_sharded_chunk_equals_one_device(four_devices):
    r = four_devices
    assert r["devices"] == 4 and r["env_spec"] == str(P("env"))
    assert r["buffer_spec"] == str(P("env")) and r["agent_spec"] == str(P())
    assert r["updates"] > 0  # the chunk did update the agent
    assert r["env_exact"]  # integer leaves (counters, replay positions, keys) exactly equal
    assert r["env_state"] < 1e-4 and r["summary"] < 1e-4


@pytest.mark.slow
def test_env_sharded_evaluation_equals_one_device(four_devices):
    assert four_devices["eval_devices"] == 4
    assert four_devices["evaluate"] < 1e-4


@pytest.mark.slow
def test_seed_sharded_runs_equal_each_seed_alone(four_devices):
    assert four_devices["seed_spec"] == str(P("seed"))
    # Integers exact; floats within float rounding (the per-device block compiles its own program).
    assert four_devices["seeds_exact"] and four_devices["seeds"] < 1e-4


def test_mesh_rules():
    devices = jax.local_devices()
    mesh = sharding.make_mesh(num_envs=4, devices=devices)
    assert mesh.axis_names == ("seed", "env") and mesh.shape["seed"] == 1 and mesh.shape["env"] == len(devices)
    fake = [object()] * 8  # make_mesh only arranges devices; it does not touch them

    def shape(**kw):
        with pytest.warns(UserWarning) if kw.pop("warns", False) else contextlib.nullcontext():
            m = sharding.make_mesh(devices=fake, **kw)
        return m.shape["seed"], m.shape["env"]

    assert shape(num_envs=16) == (1, 8)
    assert shape(seeds=4, num_envs=16) == (4, 2)
    assert shape(seeds=5, num_envs=4, warns=True) == (1, 4)
    assert shape(num_envs=6, warns=True) == (1, 2)


def test_state_layout():
    """Env fields split on their env axis, everything else replicated; the seed axis leads."""
    import jax.numpy as jnp
    from flax import struct

    @struct.dataclass
    class State:
        agent: dict
        buffer: dict
        env_state: dict
        frames: dict
        key: jax.Array
        step: jax.Array

    n = 4
    state = State(agent={"w": jnp.zeros((4, 3))}, buffer={"reward": jnp.zeros((n, 10)), "written": jnp.zeros((n,))},
                  env_state={"obs": jnp.zeros((n, 5)), "scalar": jnp.zeros(())}, frames={"camera": jnp.zeros((n, 3, 2))},
                  key=jax.random.key(0), step=jnp.zeros((), jnp.int32))
    mesh = sharding.make_mesh(num_envs=n)
    specs = jax.tree.map(lambda s: s.spec, sharding.state_sharding(state, mesh, n))
    assert specs.buffer["reward"] == P("env") and specs.env_state["obs"] == P("env")
    assert specs.frames["camera"] == P("env") and specs.env_state["scalar"] == P()
    assert specs.agent["w"] == P() and specs.step == P()  # (4, 3): not an env field, replicated
    seeded = jax.tree.map(lambda x: jnp.stack([x, x]), state)
    specs = jax.tree.map(lambda s: s.spec, sharding.state_sharding(seeded, mesh, n, seed_axis=True))
    assert specs.buffer["reward"] == P("seed", "env") and specs.step == P("seed")
    placed = sharding.shard_state(state, mesh, n)
    assert placed.buffer["reward"].sharding.spec == P("env")
    with pytest.raises(ValueError, match="seeds must be"):
        sharding.shard_seeds(None, seeds=0)
