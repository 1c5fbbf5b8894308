"""Throughput benchmarks: prints a table and appends a dated section to BENCHMARKS.md.

    python experiments/benchmark.py                      # physics, render, env, agent, train
    python experiments/benchmark.py --robosuite          # ... and the robosuite baseline rows
    python experiments/benchmark.py --only physics --batch 1,16,128
    python experiments/benchmark.py --only env,robosuite --tasks tactile_lift --batch 1,16,128
    python experiments/benchmark.py --only agent --agent-batch 256,1024,4096
    python experiments/benchmark.py --quick --no-write   # every section, small sizes, minutes
    python experiments/benchmark.py --no-write           # print only

Sections:

* ``physics``: C MuJoCo mj_step and MJX control steps/s (OSC + 10 substeps + reward).
* ``render``: camera images/s and tactile imprints/s of the ray caster, on states along a
    trajectory.
* ``env``: full env control steps/s with camera + tactile + proprio.

* ``agent``: DrQ-v2 updates/s (vtjax.agents.drqv2.update, flax) at ``--agent-batch`` for
    multipath (camera + tactile, 2 encoders), singlepath (1 encoder on the stacked images)
    and camera-only (DrQ-v2 as published), each next to a PyTorch DrQ-v2 update of the same
    shapes on the CPU (`experiments/torch_drqv2.py`; skipped with a message without torch).
* ``train``: `vtjax.train.make_train` env steps/s and updates/s over whole compiled chunks,
    the compile time of ``train_chunk``, and replay bytes per transition.
* ``robosuite`` (only on request: ``--robosuite`` or ``--only robosuite``): robosuite Lift and
    Door control steps/s with one camera (robosuite's renderer defaults, and tuned: shadows,
    reflections, anti-aliasing off) and with no camera, in its own virtual environment
    (robosuite 1.5.2 breaks on mujoco >= 3.12), created on first use in ``--robosuite-venv``.

The physics and env rows carry their states from call to call, as training does: each timed
call starts where the last ended, after a reset and ``WARMUP_STEPS`` untimed control steps,
with auto-resets at the horizon. ``--policies`` picks the actions: ``random`` (uniform) and
``scripted`` (each task's scripted policy, `vtjax/envs/scripted.py`: it presses, turns and
grasps, so the pads and the contact solver work); a row's note gives the share of its timed
steps with pad contact. The render rows time the states that follow the same warm-up.
Each measurement: compile (``lower().compile()``, timed alone), one warm-up call, then
repeated calls for at least --seconds. Rates are summed over the batch. Each row records the
process's peak host RSS during the measurement (VmHWM, reset before each row) and the device
allocator's peak (``memory_stats()``, cumulative; none on CPU). A measurement whose compiled
program would not fit in free memory, or that runs out of memory, is recorded as "OOM" and
larger batches of it are skipped. Baselines run in the same invocation, side by side, so the
printed ratios hold on a noisy machine. JAX's persistent compilation cache is turned off
(compile times would be cache loads) unless --use-cache.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import json
import os
import pathlib
import platform
import subprocess
import sys
import time

import vtjax  # sets CPU XLA flags before jax starts
from vtjax.envs import scripted
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hostmem import host_peak_mb, reset_host_peak  # a sibling module, shared with robosuite_bench.py

ROOT = pathlib.Path(__file__).resolve().parent.parent
STEPS_PER_CALL = 10  # control steps per jitted call (a lax.scan), as a training loop does
SECTIONS = ("physics", "render", "env", "agent", "train", "robosuite")
DEFAULT_SECTIONS = ("physics", "render", "env", "agent", "train")
FULL_SENSORS = ("camera", "tactile", "proprio")
ENV_PREFIX = "env camera+tactile+proprio"  # the env section's rows
# Agent configurations: (agent variant, sensors).
AGENT_CONFIGS = {
    "multipath": ("mp_drqv2", FULL_SENSORS),
    "singlepath": ("sp_drqv2", FULL_SENSORS),
    "camera-only": ("mp_drqv2", ("camera",)),
}
AGENT_TASK = "tactile_reach"  # palm: 1 tactile pad, 6-D actions, 14-D proprio
ROBOSUITE_VERSION = "1.5.2"
ROBOSUITE_MUJOCO = "3.3.7"
ROBOSUITE_ENVS = ("Lift", "Door")
ROBOSUITE_VARIANTS = ("default", "tuned", "none")
ROBOSUITE_VENV = pathlib.Path(os.environ.get("VTJAX_ROBOSUITE_VENV",
                                             pathlib.Path.home() / ".cache" / "vtjax" / "robosuite-venv"))
REPLAY_TARGET_BYTES = 30_000  # target: camera + palm tactile at most 30 KB per transition


# --------------------------------------------------------------------------------------------
# Memory: host peak RSS per row, device allocator peak, and predicted out-of-memory.


def device_peak_mb() -> float | None:
    """Largest allocator peak over local devices (MiB), or None where devices report no stats (CPU)."""
    peaks = []
    for d in jax.local_devices():
        try:
            stats = d.memory_stats()
        except Exception:  # noqa: BLE001 - backends without allocator stats raise or return None
            stats = None
        if stats and "peak_bytes_in_use" in stats:
            peaks.append(stats["peak_bytes_in_use"])
    return max(peaks) / 2**20 if peaks else None


def free_memory_bytes() -> int | None:
    """Free memory of the default device: allocator limit minus use, or MemAvailable on CPU."""
    try:
        stats = jax.local_devices()[0].memory_stats()
    except Exception:  # noqa: BLE001
        stats = None
    if stats and "bytes_limit" in stats:
        return stats["bytes_limit"] - stats.get("bytes_in_use", 0)
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


class PredictedOOM(MemoryError):
    """The compiled program needs more memory than is free: not run (recorded as OOM)."""


def is_oom(exc: BaseException) -> bool:
    text = str(exc)
    return isinstance(exc, MemoryError) or "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


def _compile(fn, *args):
    """(compiled, seconds): AOT-compiles jitted `fn` for `args`; raises PredictedOOM if it can't fit."""
    jitted = fn if hasattr(fn, "lower") else jax.jit(fn)
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    try:
        ma = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - not every backend implements it
        ma = None
    free = free_memory_bytes()
    if ma is not None and free:
        need = ma.temp_size_in_bytes + ma.output_size_in_bytes - ma.alias_size_in_bytes
        if need > 0.9 * free:
            raise PredictedOOM(f"out of memory (predicted): needs {need / 2**30:.1f} GiB, "
                               f"{free / 2**30:.1f} GiB free")
    return compiled, compile_s


def _call(fn, *args):
    """Compiles (with the memory check) and runs `fn` once."""
    compiled, _ = _compile(fn, *args)
    return jax.block_until_ready(compiled(*args))


def _timed(fn, *args, seconds: float, carry: bool = False):
    """(compile s, s per call). With `carry`, each call's output is the next call's first argument."""
    compiled, compile_s = _compile(fn, *args)
    out = jax.block_until_ready(compiled(*args))  # warm-up
    if carry:
        args = (out,) + args[1:]
    n, t0 = 0, time.perf_counter()
    while True:
        out = jax.block_until_ready(compiled(*args))
        if carry:
            args = (out,) + args[1:]
        n += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return compile_s, elapsed / n


@dataclasses.dataclass
class Runner:
    """Runs measurements into `rows`: per-row memory, OOM recorded, larger batches skipped after one."""

    rows: list = dataclasses.field(default_factory=list)
    oom_at: dict = dataclasses.field(default_factory=dict)  # what -> smallest batch that ran out

    def run(self, section: str, what: str, batch: int, bench, *args, **kwargs) -> dict:
        if what in self.oom_at and batch >= self.oom_at[what]:
            row = {"what": what, "batch": batch, "rate": None, "status": "OOM",
                   "note": f"skipped: batch {self.oom_at[what]} ran out of memory"}
        else:
            reset_host_peak()
            try:
                row = bench(*args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - only out-of-memory is recorded; the rest is raised
                if not is_oom(exc):
                    raise
                self.oom_at[what] = min(batch, self.oom_at.get(what, batch))
                row = {"what": what, "batch": batch, "rate": None, "status": "OOM",
                       "note": str(exc).strip().splitlines()[0][:120]}
                jax.clear_caches()
            row.setdefault("what", what)
            row.setdefault("batch", batch)
            row.setdefault("host_mb", host_peak_mb())
            row.setdefault("device_mb", device_peak_mb())
        row["section"] = section
        self.rows.append(row)
        print(table([row]).splitlines()[-1], flush=True)
        return row


# --------------------------------------------------------------------------------------------
# physics, render, env


WARMUP_STEPS = 50  # control steps before timing: past an episode's start (arm at home, no contact)
POLICIES = ("random", "scripted")  # uniform random actions; the task's contact-rich scripted policy


def policy_actions(env, policy: str):
    """`act(states, key) -> actions[batch, action_size]` of `policy` for a batch of `env`'s states."""
    if policy == "random":
        return lambda s, key: jax.random.uniform(key, (s.reward.shape[0], env.action_size), minval=-1, maxval=1)
    if policy == "scripted":
        act = scripted.scripted_policy(env.unwrapped)
        return lambda s, key: jax.vmap(act)(s)
    raise ValueError(f"unknown policy {policy!r}; valid: {', '.join(POLICIES)}")


def rollout(step, act, keep: bool = False):
    """`run(carry) -> carry`: STEPS_PER_CALL control steps of `step(states, actions)` under
    `act`, from where the last call ended. carry = {"states", "key", "contacts"}: contacts
    sums the pad-contact flags of every env and step. With `keep`, also the stacked states."""

    def one(carry, _):
        key, sub = jax.random.split(carry["key"])
        states = step(carry["states"], act(carry["states"], sub))
        carry = {"states": states, "key": key,
                 "contacts": carry["contacts"] + jnp.sum(states.info["contact"].astype(jnp.float32))}
        return carry, (states if keep else None)

    return lambda carry: jax.lax.scan(one, carry, None, length=STEPS_PER_CALL)


WARMUP_CALLS = -(-WARMUP_STEPS // STEPS_PER_CALL)


def start(env, batch: int, reset=None) -> dict:
    """The carry of `rollout` at `reset` (default env.reset) of `batch` envs."""
    return {"states": _call(jax.vmap(reset or env.reset), jax.random.split(jax.random.key(0), batch)),
            "key": jax.random.key(1), "contacts": jnp.zeros((), jnp.float32)}


def timed_rollout(run, carry: dict, seconds: float) -> tuple[float, float, int, dict]:
    """(compile s, s per call, timed calls, carry) of `run` carried from call to call, after
    WARMUP_CALLS untimed calls; the returned carry's contacts count the timed calls only."""
    compiled, compile_s = _compile(run, carry)
    for _ in range(WARMUP_CALLS):
        carry = compiled(carry)
    carry = jax.block_until_ready(dict(carry, contacts=jnp.zeros((), jnp.float32)))
    n, t0 = 0, time.perf_counter()
    while True:
        carry = jax.block_until_ready(compiled(carry))
        n += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return compile_s, elapsed / n, n, carry


def _rollout_row(env, batch: int, step, policy: str, seconds: float) -> dict:
    """One carried row: `step` under `policy` at `batch`, with its share of pad-contact steps."""
    act = policy_actions(env, policy)
    run = lambda c: rollout(step, act)(c)[0]
    compile_s, per_call, calls, carry = timed_rollout(run, start(env, batch), seconds)
    contact = float(carry["contacts"]) / (calls * STEPS_PER_CALL * batch)
    return {"rate": batch * STEPS_PER_CALL / per_call, "unit": "control steps/s", "compile_s": compile_s,
            "task": env.name, "policy": policy,
            "note": f"{policy} actions, carried; pad contact in {contact:.0%} of timed steps"}


def bench_physics(task: str, batch: int, seconds: float, policy: str = "random") -> dict:
    """MJX env control steps/s (OSC + 10 physics substeps + reward + auto-reset), carried."""
    env = vtjax.make(task, sensors=("proprio",))
    return _rollout_row(env, batch, jax.vmap(env.step), policy, seconds)


def bench_full_env(task: str, batch: int, seconds: float, size: int = 84, policy: str = "random") -> dict:
    """Env control steps/s with camera + tactile + proprio (physics + both renderers), carried."""
    env = vtjax.make(task, sensors=FULL_SENSORS, image_size=size)
    return _rollout_row(env, batch, env.batch_step, policy, seconds)


@functools.lru_cache(maxsize=1)  # camera and tactile rows of one (task, batch, policy) share them
def trajectory_states(task: str, batch: int, policy: str, size: int):
    """(env, states[STEPS_PER_CALL, batch]): the physics states that follow WARMUP_STEPS control
    steps of `policy` from a reset, without their images."""
    env = vtjax.make(task, sensors=FULL_SENSORS, image_size=size)
    core = env.unwrapped
    physics = jax.vmap(core.step_unobserved)
    act = policy_actions(env, policy)
    run = jax.jit(rollout(physics, act, keep=True))
    carry = start(env, batch, reset=core.reset_unobserved)
    for _ in range(WARMUP_CALLS):
        carry, states = run(carry)
    return env, jax.block_until_ready(run(carry)[1])


def bench_render(task: str, batch: int, seconds: float, what: str, size: int = 84, policy: str = "random") -> dict:
    """Camera images/s or tactile imprints/s (all pads of one env = one imprint each) of the
    STEPS_PER_CALL states that follow WARMUP_STEPS control steps of `policy`."""
    env, states = trajectory_states(task, batch, policy, size)
    if what == "camera":
        one = jax.vmap(lambda s: env.render(s)["rgb"])
        per_call = batch * STEPS_PER_CALL
    else:
        one = jax.vmap(lambda s: env.imprints(s.data, s.info["sys"]))
        per_call = batch * STEPS_PER_CALL * len(env.pad_geoms)
    compile_s, dt = _timed(lambda s: jax.lax.map(one, s), states, seconds=seconds)
    unit = "images/s" if what == "camera" else "imprints/s"
    return {"rate": per_call / dt, "unit": unit, "compile_s": compile_s,
            "note": f"the {STEPS_PER_CALL} states after {WARMUP_STEPS} control steps of {policy} actions"}


def bench_c_mujoco(task: str, seconds: float) -> dict:
    """C MuJoCo mj_step on the same model (no controller), as control steps/s (10 substeps each)."""
    env = vtjax.make(task, sensors=("proprio",))
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:7] = vtjax.envs.panda.INIT_QPOS
    mujoco.mj_forward(m, d)
    n, t0 = 0, time.perf_counter()
    while True:  # at least one round of 100 steps
        for _ in range(100):
            mujoco.mj_step(m, d)
        n += 100
        if time.perf_counter() - t0 >= seconds:
            break
    rate = n / (time.perf_counter() - t0)
    return {"rate": rate / env.n_substeps, "unit": "control steps/s", "compile_s": 0.0,
            "note": f"{rate:,.0f} physics steps/s"}


# --------------------------------------------------------------------------------------------
# agent: flax DrQ-v2 update and the PyTorch baseline


@functools.lru_cache(maxsize=None)
def frame_spec(task: str, sensors: tuple, size: int) -> tuple[dict, int]:
    """(one env frame's fields as the training loop stores them, action size) of `task`."""
    from vtjax.train import env_frame

    kwargs = {"image_size": size} if any(s in sensors for s in ("camera", "tactile")) else {}
    env = vtjax.make(task, sensors=tuple(sensors), **kwargs)
    spec = jax.eval_shape(lambda k: (lambda s: env_frame(s.obs, s.info["contact"]))(env.reset(k)),
                          jax.random.key(0))
    return spec, env.action_size


def random_agent_batch(spec: dict, action_size: int, batch: int, frame_stack: int, seed: int = 0) -> dict:
    """A replay-sample-shaped batch of random stacked observations (as `replay.sample` returns)."""
    from vtjax.agents import frame_stack as fs

    rng = np.random.default_rng(seed)

    def frames():
        out = {}
        for name, s in spec.items():
            shape = (batch, frame_stack) + tuple(s.shape)
            if s.dtype == jnp.uint8:
                out[name] = rng.integers(0, 256, shape, dtype=np.uint8)
            elif s.dtype == jnp.bool_:
                out[name] = rng.random(shape) < 0.5
            else:
                out[name] = rng.standard_normal(shape, dtype=np.float32)
        return fs.stack_frames(jax.tree.map(jnp.asarray, out))

    return {"obs": frames(), "next_obs": frames(),
            "action": jnp.asarray(rng.uniform(-1, 1, (batch, action_size)).astype(np.float32)),
            "reward": jnp.asarray(rng.random(batch, dtype=np.float32)),
            "discount": jnp.full((batch,), 0.99**3, jnp.float32)}


def describe_agent_input(spec: dict, frame_stack: int, fusion: str) -> str:
    parts = []
    images = {k: spec[k].shape[-1] * frame_stack for k in ("camera", "tactile") if k in spec}
    if fusion == "singlepath":
        parts.append(f"1 encoder on {sum(images.values())} ch")
    else:
        parts += [f"{k} {c} ch" for k, c in images.items()]
    if "proprio" in spec:
        parts.append(f"proprio {spec['proprio'].shape[0] * frame_stack}")
    return " + ".join(parts)


def bench_agent_update(config_name: str, batch: int, size: int, updates_per_call: int, seconds: float) -> dict:
    """Flax DrQ-v2 updates/s: `updates_per_call` updates in one compiled lax.scan, state donated."""
    from vtjax.agents import drqv2, make_config

    variant, sensors = AGENT_CONFIGS[config_name]
    spec, action_size = frame_spec(AGENT_TASK, sensors, size)
    spec = {k: v for k, v in spec.items() if k in sensors or (k == "contact" and "tactile" in sensors)}
    config = make_config(variant, batch_size=batch)
    # A copy: init's target critic shares the critic's buffers, and the state is donated.
    state = jax.tree.map(jnp.copy, drqv2.init(jax.random.key(0), config, spec, action_size))
    data = random_agent_batch(spec, action_size, batch, config.frame_stack)
    step = jnp.int32(100_000)

    def run(state, data, key):
        def one(s, k):
            s, metrics = drqv2.update(s, data, k, step)
            return s, metrics["critic_loss"]
        return jax.lax.scan(one, state, jax.random.split(key, updates_per_call))[0]

    compile_s, per_call = _timed(jax.jit(run, donate_argnums=0), state, data, jax.random.key(1),
                                 seconds=seconds, carry=True)
    return {"rate": updates_per_call / per_call, "unit": "updates/s", "compile_s": compile_s,
            "note": f"{describe_agent_input(spec, config.frame_stack, config.fusion)}; "
                    f"compile: scan of {updates_per_call} update(s)"}


def torch_available() -> tuple[bool, str]:
    try:
        import torch
    except ImportError:
        return False, ("skipped: torch not installed (pip install -e '.[bench]', or "
                       "pip install torch==2.13.0 for the CPU build)")
    return True, torch.__version__


def bench_torch_update(config_name: str, batch: int, size: int, updates_per_call: int, seconds: float,
                       threads: int | None = None) -> dict:
    """PyTorch DrQ-v2 updates/s of the same shapes as `bench_agent_update` (eager, CPU)."""
    import importlib.util

    import torch

    # Loaded from beside this script by path: the script may be loaded from elsewhere (the tests).
    torch_drqv2 = sys.modules.get("torch_drqv2")
    if torch_drqv2 is None:
        spec = importlib.util.spec_from_file_location("torch_drqv2", pathlib.Path(__file__).with_name("torch_drqv2.py"))
        torch_drqv2 = sys.modules["torch_drqv2"] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(torch_drqv2)

    variant, sensors = AGENT_CONFIGS[config_name]
    spec, action_size = frame_spec(AGENT_TASK, sensors, size)
    stack = 3
    channels = {k: spec[k].shape[-1] * stack for k in ("camera", "tactile") if k in sensors}
    proprio = spec["proprio"].shape[0] * stack if "proprio" in sensors else 0
    singlepath = variant == "sp_drqv2"
    encoders = {"singlepath": sum(channels.values())} if singlepath else channels
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    agent = torch_drqv2.DrQV2(encoders, size, proprio, action_size, singlepath=singlepath)
    data = torch_drqv2.random_batch(batch, channels, size, proprio, action_size)
    t0 = time.perf_counter()
    agent.update(data)  # first update (allocator warm-up): reported in the compile column
    first_s = time.perf_counter() - t0
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(updates_per_call):
            agent.update(data)
        n += updates_per_call
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            break
    return {"rate": n / elapsed, "unit": "updates/s", "compile_s": None,
            "note": f"torch {torch.__version__} eager, {torch.get_num_threads()} threads; "
                    f"first update {first_s:.2f} s"}


# --------------------------------------------------------------------------------------------
# train: the whole compiled training chunk, and replay bytes per transition


def train_config(num_envs: int, size: int, batch_size: int, chunk_steps: int, capacity: int):
    """The train section's config: TactileReach, camera + tactile + proprio, mp_drqv2.

    Agent defaults except: `batch_size`, a `capacity`-transition replay (the paper's 600,000
    would not fit a CPU's memory at 84 x 84) and seed frames cut to 4 steps per env, the
    fewest after which the replay holds a full n-step transition, so timed chunks all update.
    """
    from vtjax.agents import make_config
    from vtjax.train import TrainConfig

    agent = make_config("mp_drqv2", batch_size=batch_size, replay_capacity=max(capacity, 64 * num_envs),
                        num_seed_frames=4 * num_envs)
    return TrainConfig(task="tactile_reach", sensors=FULL_SENSORS, agent=agent, num_envs=num_envs, image_size=size,
                       chunk_steps=chunk_steps)


def bench_train(num_envs: int, size: int, batch_size: int, chunk_steps: int, capacity: int, seconds: float) -> dict:
    from vtjax.train import make_train

    cfg = train_config(num_envs, size, batch_size, chunk_steps, capacity)
    trainer = make_train(cfg)
    t0 = time.perf_counter()
    ts = _call(trainer.init, jax.random.key(0))
    init_s = time.perf_counter() - t0
    compiled, compile_s = _compile(trainer.train_chunk, ts)
    # Warm-up chunks until past the seed frames (at least one), so every timed chunk updates.
    while True:
        ts, summary = jax.block_until_ready(compiled(ts))
        if int(ts.step) >= cfg.agent.num_seed_frames + num_envs:
            break
    chunks, updates, t0 = 0, 0.0, time.perf_counter()
    while True:
        ts, summary = jax.block_until_ready(compiled(ts))
        chunks += 1
        updates += float(summary["updates"])
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            break
    return {"rate": chunks * chunk_steps * num_envs / elapsed, "unit": "env steps/s", "compile_s": compile_s,
            "note": f"{updates / elapsed:.2f} updates/s; compile: train_chunk ({chunk_steps} iterations); "
                    f"init {init_s:.1f} s with its compile"}


def replay_bytes(task: str, size: int) -> dict:
    from vtjax.agents import replay

    spec, action_size = frame_spec(task, FULL_SENSORS, size)
    total = replay.bytes_per_transition(spec, action_size)
    parts = ", ".join(f"{k} {int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize:,} B" for k, s in spec.items())
    pads = spec["tactile"].shape[-1]
    note = f"{parts}; single uint8 frames"
    if pads == 1 and size == 84:
        note += f"; target <= {REPLAY_TARGET_BYTES:,} B: {'met' if total <= REPLAY_TARGET_BYTES else 'NOT met'}"
    return {"rate": total, "unit": "bytes/transition", "compile_s": None, "note": note,
            "host_mb": None, "device_mb": None}


# --------------------------------------------------------------------------------------------
# robosuite: its own virtual environment, one subprocess per row


def _venv_python(venv: pathlib.Path) -> pathlib.Path:
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def _venv_ready(py: pathlib.Path) -> bool:
    if not py.exists():
        return False
    check = (f"import mujoco, robosuite; assert mujoco.__version__ == {ROBOSUITE_MUJOCO!r}, mujoco.__version__")
    return subprocess.run([str(py), "-c", check], capture_output=True, env=_child_env("disable")).returncode == 0


def ensure_robosuite_venv(venv: pathlib.Path = ROBOSUITE_VENV, log=print) -> pathlib.Path:
    """robosuite's own venv (created once): robosuite 1.5.2, its mujoco replaced by mujoco 3.3.7.

    robosuite 1.5.2 fails on mujoco >= 3.12 (a joint-type assertion), and pip installs the
    newest mujoco with it, so mujoco and the packages newer mujoco releases split off
    (mujoco-core, mujoco-studio, mujoco-studio-wasm) are uninstalled before mujoco 3.3.7 goes
    in. Returns the venv's python.
    """
    py = _venv_python(venv)
    if _venv_ready(py):
        return py
    log(f"creating the robosuite venv in {venv} (robosuite {ROBOSUITE_VERSION}, mujoco {ROBOSUITE_MUJOCO}) ...")
    venv.parent.mkdir(parents=True, exist_ok=True)
    steps = [
        [sys.executable, "-m", "venv", str(venv)],
        [str(py), "-m", "pip", "install", "-q", f"robosuite=={ROBOSUITE_VERSION}"],
        [str(py), "-m", "pip", "uninstall", "-y", "-q", "mujoco", "mujoco-core", "mujoco-studio", "mujoco-studio-wasm"],
        [str(py), "-m", "pip", "install", "-q", f"mujoco=={ROBOSUITE_MUJOCO}"],
    ]
    for cmd in steps:
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"`{' '.join(cmd)}` failed ({done.returncode}):\n{done.stderr[-2000:]}")
    if not _venv_ready(py):
        raise RuntimeError(f"{venv}: robosuite with mujoco {ROBOSUITE_MUJOCO} does not import")
    return py


def _child_env(gl: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "XLA_FLAGS")}
    env["MUJOCO_GL"] = gl
    if gl in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = gl
    return env


def bench_robosuite(py: pathlib.Path, env_name: str, variant: str, size: int, seconds: float,
                    horizon: int = 500) -> dict:
    """One robosuite row from `experiments/robosuite_bench.py` in its venv; EGL, else OSMesa."""
    cmd = [str(py), str(ROOT / "experiments" / "robosuite_bench.py"), "--env", env_name, "--camera", variant,
           "--size", str(size), "--seconds", str(seconds), "--horizon", str(horizon)]
    errors = []
    for gl in (("egl", "osmesa") if variant != "none" else ("disable",)):
        done = subprocess.run(cmd, capture_output=True, text=True, env=_child_env(gl), timeout=600 + 4 * seconds)
        if done.returncode == 0:
            out = json.loads(done.stdout.strip().splitlines()[-1])
            camera = {"default": f"{size}px camera, robosuite renderer defaults",
                      "tuned": f"{size}px camera, shadows/reflections/anti-aliasing off",
                      "none": "no camera"}[variant]
            note = f"{camera}; robosuite {out['robosuite']}, mujoco {out['mujoco']}"
            if out["gl"]:
                note += f", MUJOCO_GL={out['gl']}"
            return {"rate": out["steps_per_s"], "unit": "control steps/s", "compile_s": None,
                    "host_mb": out["host_mb"], "device_mb": None, "note": note, "gl": out["gl"]}
        errors.append(f"MUJOCO_GL={gl}: " + (done.stderr.strip().splitlines() or ["(no output)"])[-1])
    raise RuntimeError(f"robosuite {env_name} ({variant}) failed: {' | '.join(errors)}")


def _failed(exc: BaseException) -> dict:
    print(f"robosuite baseline failed: {exc}", file=sys.stderr, flush=True)
    return {"rate": None, "status": "failed", "unit": "control steps/s", "host_mb": None, "device_mb": None,
            "note": " ".join(str(exc).split())[:200]}


def _tolerant(bench):
    """`bench`, with a failure of the external baseline recorded as a "failed" row, not raised."""

    def run(*args):
        try:
            return bench(*args)
        except (RuntimeError, OSError, subprocess.TimeoutExpired, json.JSONDecodeError) as exc:
            return _failed(exc)

    return run


# --------------------------------------------------------------------------------------------
# report


def versions() -> str:
    import flax
    import optax
    from mujoco import mjx  # noqa: F401

    out = (f"python {platform.python_version()}, jax {jax.__version__} ({jax.default_backend()}), "
           f"mujoco {mujoco.__version__}, flax {flax.__version__}, optax {optax.__version__}")
    ok, torch_version = torch_available()
    return out + (f", torch {torch_version}" if ok else "")


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    devices = ", ".join(sorted({d.device_kind for d in jax.devices()}))
    return f"{cpu}, {os.cpu_count()} cores, {len(jax.devices())} device(s): {devices}"


def _fmt(value, spec: str, empty: str = "") -> str:
    return empty if value is None else format(value, spec)


def table(rows: list[dict]) -> str:
    out = ["| what | batch | rate | unit | compile s | host peak MB | device peak MB | note |",
           "|---|---:|---:|---|---:|---:|---:|---|"]
    for r in rows:
        rate = r.get("status", "") if r.get("rate") is None else f"{r['rate']:,.{2 if r['rate'] < 10 else 0}f}"
        out.append(f"| {r['what']} | {r['batch']} | {rate} | {r.get('unit', '')} | {_fmt(r.get('compile_s'), '.1f')} "
                   f"| {_fmt(r.get('host_mb'), ',.0f')} | {_fmt(r.get('device_mb'), ',.0f')} | {r.get('note', '')} |")
    return "\n".join(out)


def memory_table(rows: list[dict]) -> str:
    out = ["| section | host peak MB | device peak MB |", "|---|---:|---:|"]
    for section in dict.fromkeys(r["section"] for r in rows):
        host = [r["host_mb"] for r in rows if r["section"] == section and r.get("host_mb") is not None]
        dev = [r["device_mb"] for r in rows if r["section"] == section and r.get("device_mb") is not None]
        out.append(f"| {section} | {_fmt(max(host) if host else None, ',.0f', '-')} "
                   f"| {_fmt(max(dev) if dev else None, ',.0f', '-')} |")
    return "\n".join(out)


def _best(rows, section: str, prefix: str, suffix: str = ""):
    """The fastest row of `section` whose `what` starts with `prefix` and ends with `suffix`."""
    ok = [r for r in rows if r["section"] == section and r["what"].startswith(prefix) and r["what"].endswith(suffix)
          and r.get("rate")]
    return max(ok, key=lambda r: r["rate"]) if ok else None


def ratios(rows: list[dict]) -> list[str]:
    """The side-by-side ratios of this run: vtjax env (each task and policy, its fastest batch)
    vs robosuite, scripted vs random actions, flax update vs torch update."""
    lines = []
    env_rows = [r for r in rows if r["section"] == "env" and r.get("rate") and r.get("task")]

    def best(task, policy):
        mine = [r for r in env_rows if r["task"] == task and r["policy"] == policy]
        return max(mine, key=lambda r: r["rate"]) if mine else None

    cells = [(t, p) for t in vtjax.TASKS for p in POLICIES if best(t, p)]
    for variant, label in (("default", "with camera"), ("tuned", "with tuned camera")):
        for rs_env, own in (("Lift", None), ("Door", "door")):
            other = _best(rows, "robosuite", f"robosuite {rs_env} {variant}")
            for task, policy in cells if other else ():
                if own is None or task == own:
                    r = best(task, policy)
                    lines.append(f"vtjax env {task} ({policy} actions, carried, batch {r['batch']}) / robosuite "
                                 f"{rs_env} {label}: {r['rate'] / other['rate']:.1f}x ({r['rate']:,.0f} vs "
                                 f"{other['rate']:.1f} control steps/s)")
    for task in vtjax.TASKS:
        for b in sorted({r["batch"] for r in env_rows if r["task"] == task}):
            pair = {r["policy"]: r for r in env_rows if r["task"] == task and r["batch"] == b}
            if "random" in pair and "scripted" in pair:
                lines.append(f"vtjax env {task}, batch {b}: scripted / random actions "
                             f"{pair['scripted']['rate'] / pair['random']['rate']:.2f}x "
                             f"({pair['scripted']['rate']:,.0f} vs {pair['random']['rate']:,.0f} control steps/s)")
    for r in rows:
        if r["section"] == "agent" and r["what"].startswith("agent flax") and r.get("rate"):
            twin = r["what"].replace("agent flax", "agent torch")
            other = [t for t in rows if t["what"] == twin and t["batch"] == r["batch"] and t.get("rate")]
            if other:
                lines.append(f"{r['what'].removeprefix('agent flax ')} DrQ-v2 update, batch {r['batch']}: vtjax / "
                             f"torch {r['rate'] / other[0]['rate']:.2f}x ({r['rate']:.2f} vs "
                             f"{other[0]['rate']:.2f} updates/s)")
    return lines


# --------------------------------------------------------------------------------------------
# command line


def _int_list(p, flag: str, text: str) -> list[int]:
    try:
        values = [int(b) for b in text.split(",") if b]
    except ValueError:
        p.error(f"{flag} must be a comma list of integers, got {text!r}")
    if not values or any(v <= 0 for v in values):
        p.error(f"{flag} values must be positive integers, got {text!r}")
    return values


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default=None,
                   help=f"comma list of sections: {', '.join(SECTIONS)} (default: all but robosuite)")
    p.add_argument("--robosuite", action="store_true", help="add the robosuite section (creates its venv once)")
    p.add_argument("--tasks", default=None, help="comma list of tasks (default: all; --quick: tactile_reach)")
    p.add_argument("--batch", default=None,
                   help="env batch sizes for physics, render, env (default: 1,16,128; up to 4096 where memory "
                        "allows; --quick: 4)")
    p.add_argument("--policies", default=",".join(POLICIES),
                   help=f"comma list of {', '.join(POLICIES)}: the actions the physics, render and env rows are "
                        "carried under (default: both)")
    p.add_argument("--agent-batch", default=None, help="DrQ-v2 update batch sizes (default: 256; --quick: 32)")
    p.add_argument("--agent-configs", default=",".join(AGENT_CONFIGS),
                   help=f"comma list of {', '.join(AGENT_CONFIGS)} (default: all)")
    p.add_argument("--updates-per-call", type=int, default=None,
                   help="DrQ-v2 updates per compiled call, a lax.scan (default: 5; --quick: 1)")
    p.add_argument("--torch-threads", type=int, default=None,
                   help="torch.set_num_threads for the PyTorch baseline (default: torch's own default)")
    p.add_argument("--train-envs", default=None, help="num_envs of the train section (default: 2,16; --quick: 2)")
    p.add_argument("--train-batch", type=int, default=None, help="update batch of the train section (default 256)")
    p.add_argument("--train-chunk", type=int, default=None, help="iterations per train chunk (default 10; --quick 4)")
    p.add_argument("--train-capacity", type=int, default=20_000,
                   help="replay transitions of the train section (default 20,000)")
    p.add_argument("--image-size", type=int, default=84, help="camera/tactile image size (default 84)")
    p.add_argument("--robosuite-envs", default=",".join(ROBOSUITE_ENVS), help="default: Lift,Door")
    p.add_argument("--robosuite-venv", type=pathlib.Path, default=ROBOSUITE_VENV,
                   help=f"robosuite's virtual environment (default {ROBOSUITE_VENV}; VTJAX_ROBOSUITE_VENV)")
    p.add_argument("--seconds", type=float, default=None,
                   help="minimum timed seconds per measurement (default: 3; --quick: 0.5)")
    p.add_argument("--quick", action="store_true",
                   help="small sizes and short timings for a smoke run (flags given explicitly still win)")
    p.add_argument("--use-cache", action="store_true",
                   help="keep JAX's persistent compilation cache on (compile times then measure cache loads)")
    p.add_argument("--no-write", action="store_true", help="print the table but do not append to BENCHMARKS.md")
    args = p.parse_args(argv)

    q = args.quick
    if args.only is None:
        sections = list(DEFAULT_SECTIONS)
    else:
        sections = [s for s in args.only.split(",") if s]
    if args.robosuite and "robosuite" not in sections:
        sections.append("robosuite")
    bad = [s for s in sections if s not in SECTIONS]
    if bad or not sections:
        p.error(f"unknown section(s) {', '.join(bad) or '(none)'}; valid: {', '.join(SECTIONS)}")
    args.sections = [s for s in SECTIONS if s in sections]
    args.tasks = [t for t in (args.tasks or ("tactile_reach" if q else ",".join(vtjax.TASKS))).split(",") if t]
    for t in args.tasks:
        if t not in vtjax.TASKS:
            p.error(f"unknown task {t!r}; valid: {', '.join(vtjax.TASKS)}")
    args.batches = _int_list(p, "--batch", args.batch or ("4" if q else "1,16,128"))
    args.agent_batches = _int_list(p, "--agent-batch", args.agent_batch or ("32" if q else "256"))
    args.train_envs = _int_list(p, "--train-envs", args.train_envs or ("2" if q else "2,16"))
    args.agent_configs = [c for c in args.agent_configs.split(",") if c]
    bad = [c for c in args.agent_configs if c not in AGENT_CONFIGS]
    if bad or not args.agent_configs:
        p.error(f"unknown agent config(s) {bad}; valid: {', '.join(AGENT_CONFIGS)}")
    args.policies = [x for x in args.policies.split(",") if x]
    bad = [x for x in args.policies if x not in POLICIES]
    if bad or not args.policies:
        p.error(f"unknown policy(s) {bad}; valid: {', '.join(POLICIES)}")
    args.robosuite_envs = [e for e in args.robosuite_envs.split(",") if e]
    args.updates_per_call = args.updates_per_call or (1 if q else 5)
    args.train_batch = args.train_batch or 256
    args.train_chunk = args.train_chunk or (4 if q else 10)
    args.seconds = args.seconds if args.seconds is not None else (0.5 if q else 3.0)
    for name in ("updates_per_call", "train_batch", "train_chunk", "train_capacity"):
        if getattr(args, name) <= 0:
            p.error(f"--{name.replace('_', '-')} must be positive")
    if args.image_size < 16:
        p.error("--image-size must be at least 16 (the DrQ-v2 encoder's smallest input)")
    if args.seconds < 0:
        p.error("--seconds must be non-negative")
    return args


def benchmark(argv=None) -> tuple[list[dict], str]:
    """Runs the requested sections; returns (rows, the markdown section it prints)."""
    args = parse_args(argv)
    cache_was = jax.config.jax_enable_compilation_cache
    if not args.use_cache:
        jax.config.update("jax_enable_compilation_cache", False)
    runner = Runner()
    size, secs = args.image_size, args.seconds
    try:
        if "physics" in args.sections:
            for task in args.tasks:
                runner.run("physics", f"C MuJoCo {task} (mj_step, no controller)", 1, bench_c_mujoco, task, secs)
                for policy in args.policies:
                    for b in args.batches:
                        runner.run("physics", f"physics {task}, {policy}", b, bench_physics, task, b, secs, policy)
        if "render" in args.sections:
            for task in args.tasks:
                for policy in args.policies:
                    for b in args.batches:
                        for what in ("camera", "tactile"):
                            runner.run("render", f"{what} {size}px {task}, {policy}", b, bench_render, task, b, secs,
                                       what, size, policy)
        if "env" in args.sections:
            for task in args.tasks:
                for policy in args.policies:
                    for b in args.batches:
                        runner.run("env", f"{ENV_PREFIX} {size}px {task}, {policy}", b, bench_full_env, task, b,
                                   secs, size, policy)
        if "agent" in args.sections:
            have_torch, torch_msg = torch_available()
            for name in args.agent_configs:
                for b in args.agent_batches:
                    runner.run("agent", f"agent flax {name} {size}px", b, bench_agent_update, name, b, size,
                               args.updates_per_call, secs)
                    label = f"agent torch {name} {size}px"
                    if have_torch:
                        runner.run("agent", label, b, bench_torch_update, name, b, size, args.updates_per_call, secs,
                                   args.torch_threads)
                    else:
                        runner.run("agent", label, b, lambda: {"rate": None, "status": "skipped", "unit": "updates/s",
                                                               "note": torch_msg})
        if "train" in args.sections:
            for n in args.train_envs:
                label = (f"train tactile_reach mp_drqv2 camera+tactile+proprio {size}px, update batch "
                         f"{args.train_batch}, replay {args.train_capacity:,}")
                runner.run("train", label, n, bench_train, n, size, args.train_batch, args.train_chunk,
                           args.train_capacity, secs)
            runner.run("train", f"replay camera + palm tactile {size}px (tactile_reach)", 1, replay_bytes,
                       "tactile_reach", size)
            runner.run("train", f"replay camera + 2 finger pads {size}px (tactile_lift)", 1, replay_bytes,
                       "tactile_lift", size)
        if "robosuite" in args.sections:
            try:
                py = ensure_robosuite_venv(args.robosuite_venv)
            except (OSError, RuntimeError) as exc:  # no network, no venv module: say so, keep the other rows
                py = None
                runner.run("robosuite", "robosuite (venv)", 1, _failed, exc)
            for env_name in args.robosuite_envs if py else ():
                for variant in ROBOSUITE_VARIANTS:
                    runner.run("robosuite", f"robosuite {env_name} {variant}", 1, _tolerant(bench_robosuite), py,
                               env_name, variant, size, secs)
    finally:
        jax.config.update("jax_enable_compilation_cache", cache_was)

    rows = runner.rows
    header = (f"## Benchmark run: {', '.join(args.sections)} "
              f"({jax.devices()[0].device_kind}, {datetime.date.today().isoformat()})\n\n"
              f"Machine: {machine()}  \nVersions: {versions()}  \n"
              f"Command: `python experiments/benchmark.py {' '.join(argv if argv is not None else sys.argv[1:])}`\n\n")
    text = header + table(rows) + "\n\nPeak memory per section:\n\n" + memory_table(rows)
    if "train" in args.sections:
        cfg = train_config(args.train_envs[0], size, args.train_batch, args.train_chunk, args.train_capacity)
        text += (f"\n\nTrain config: task {cfg.task}, sensors {'+'.join(cfg.sensors)}, agent {cfg.agent.variant} "
                 f"(update batch {cfg.agent.batch_size}, replay {cfg.agent.replay_capacity:,} transitions, "
                 f"1 update per {cfg.agent.update_every_steps} agent steps, seed frames 4 per env), "
                 f"chunk {cfg.chunk_steps} iterations, image {size} px; rate = agent steps (all envs) per second")
    lines = ratios(rows)
    if lines:
        text += "\n\nRatios (this run):\n\n" + "\n".join(f"- {line}" for line in lines)
    return rows, text


def main(argv=None) -> int:
    args = parse_args(argv)
    rows, text = benchmark(argv)
    print()
    print(text)
    if not args.no_write:
        path = ROOT / "BENCHMARKS.md"
        existing = path.read_text() if path.exists() else "# Benchmarks\n\nProduced by `experiments/benchmark.py`.\n"
        path.write_text(existing.rstrip() + "\n\n" + text + "\n")
        print(f"\nappended to {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
