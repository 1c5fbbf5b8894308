"""vtjax.runs.memory: the train state's size against the device's free memory."""

import pathlib

import jax
import jax.numpy as jnp
import pytest

from vtjax.config import TrainConfig, make_config
from vtjax.runs.errors import RunError
from vtjax.runs.memory import available_memory, check_memory, nbytes


class _Device:
    platform = "gpu"

    def __init__(self, stats):
        self._stats = stats

    def memory_stats(self):
        return self._stats

    def __str__(self):
        return "cuda:0"


def _buffer_template(capacity: int, num_envs: int = 2):
    from vtjax.agents import replay

    spec = {"camera": jax.ShapeDtypeStruct((16, 16, 3), jnp.uint8), "proprio": jax.ShapeDtypeStruct((14,), jnp.float32),
            "contact": jax.ShapeDtypeStruct((), jnp.bool_)}
    buffer = jax.eval_shape(lambda: replay.init(spec, 6, num_envs, capacity=capacity))
    from flax import struct as flax_struct

    @flax_struct.dataclass
    class TS:
        buffer: object

    return TS(buffer=buffer), replay.bytes_per_transition(spec, 6)


def test_memory_check_uses_the_devices_allocator_limit_and_names_both_numbers():
    template, per = _buffer_template(10_000)
    cfg = TrainConfig(num_envs=2, agent=make_config("mp_drqv2", replay_capacity=10_000))
    needed = nbytes(template)
    assert needed == per * 10_000 + 4 * 2  # the slots plus the written counters
    est = check_memory(template, cfg, device=_Device({"bytes_limit": needed + 10, "bytes_in_use": 0}))
    assert est["replay"] == per * 10_000 and est["available"] == needed + 10
    with pytest.raises(RunError) as e:
        check_memory(template, cfg, device=_Device({"bytes_limit": 10**6, "bytes_in_use": 4000}))
    msg = str(e.value)
    assert type(e.value) is RunError  # the library's error, not a script's UsageError
    assert f"{per * 10_000:,} bytes" in msg and f"{per:,} bytes per transition x 10,000 transitions" in msg
    assert f"{10**6 - 4000:,} bytes" in msg and "cuda:0 (memory_stats)" in msg and "replay_capacity" in msg
    # A device without memory_stats is not checked (the estimate says why).
    assert check_memory(template, cfg, device=_Device(None))["available"] is None


def test_host_memory_comes_from_proc_meminfo():
    available, source = available_memory(jax.devices("cpu")[0])
    for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemAvailable:"):
            expected = int(line.split()[1]) * 1024
    assert abs(available - expected) < 2**30 and "MemAvailable" in source
