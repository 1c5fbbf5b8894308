"""The agent section: flax DrQ-v2 updates/s beside a PyTorch DrQ-v2 update of the same shapes."""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

import vtjax

from bench.common import FULL_SENSORS, repeat, timed

# Agent configurations: (agent variant, sensors).
AGENT_CONFIGS = {
    "multipath": ("mp_drqv2", FULL_SENSORS),
    "singlepath": ("sp_drqv2", FULL_SENSORS),
    "camera-only": ("mp_drqv2", ("camera",)),
}
AGENT_TASK = "tactile_reach"  # palm: 1 tactile pad, 6-D actions, 14-D proprio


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


def update_inputs(config_name: str, batch: int, size: int) -> tuple[dict, object, object, dict]:
    """(frame spec, agent config, a fresh agent state, a random batch) of an update benchmark."""
    from vtjax.agents import drqv2
    from vtjax.config import make_config

    variant, sensors = AGENT_CONFIGS[config_name]
    spec, action_size = frame_spec(AGENT_TASK, sensors, size)
    spec = {k: v for k, v in spec.items() if k in sensors or (k == "contact" and "tactile" in sensors)}
    config = make_config(variant, batch_size=batch)
    # A copy: init's target critic shares the critic's buffers, and the state is donated.
    state = jax.tree.map(jnp.copy, drqv2.init(jax.random.key(0), config, spec, action_size))
    return spec, config, state, random_agent_batch(spec, action_size, batch, config.frame_stack)


MATMUL_SIDE = 1024  # the dense-matmul row: float32 n x n by n x n, the cores' reachable FLOP rate


def bench_matmul(n: int, matmuls_per_call: int, seconds: float) -> dict:
    """This machine's dense float32 matmul rate (GFLOP/s): `matmuls_per_call` chained n x n
    products in one compiled lax.scan (each depends on the last, so none is skipped), by an
    orthogonal matrix so that the values stay finite however many calls run, at full float32
    precision (no TF32 on a GPU)."""
    a = jnp.linalg.qr(jax.random.normal(jax.random.key(0), (n, n), jnp.float32))[0]

    def run(c, a):
        step = lambda c, _: (jnp.dot(c, a, precision=jax.lax.Precision.HIGHEST), None)  # noqa: E731
        return jax.lax.scan(step, c, None, length=matmuls_per_call)[0]

    compile_s, per_call = timed(jax.jit(run, donate_argnums=0), jnp.eye(n, dtype=jnp.float32), a,
                                seconds=seconds, carry=True)
    return {"rate": 2 * n**3 * matmuls_per_call / per_call / 1e9, "unit": "GFLOP/s", "compile_s": compile_s,
            "note": f"jnp.dot, float32 {n} x {n}, {matmuls_per_call} chained per call"}


def update_flops(state, data, key, step) -> float | None:
    """FLOPs of one DrQ-v2 update (convolutions forward and backward included), from XLA's cost
    analysis of its lowered program; None where the backend gives none."""
    from vtjax.agents import drqv2

    try:
        cost = jax.jit(drqv2.update).lower(state, data, key, step).cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend implements it
        return None
    cost = cost[0] if isinstance(cost, list) else cost
    return float(cost["flops"]) if cost and cost.get("flops") else None


def bench_agent_update(config_name: str, batch: int, size: int, updates_per_call: int, seconds: float) -> dict:
    """Flax DrQ-v2 updates/s: `updates_per_call` updates in one compiled lax.scan, state donated;
    with the FLOPs of one update and the GFLOP/s they make at that rate."""
    from vtjax.agents import drqv2

    spec, config, state, data = update_inputs(config_name, batch, size)
    step = jnp.int32(100_000)
    flops = update_flops(state, data, jax.random.key(1), step)  # a scan's cost counts its body once

    def run(state, data, key):
        def one(s, k):
            s, metrics = drqv2.update(s, data, k, step)
            return s, metrics["critic_loss"]
        return jax.lax.scan(one, state, jax.random.split(key, updates_per_call))[0]

    compile_s, per_call = timed(jax.jit(run, donate_argnums=0), state, data, jax.random.key(1),
                                seconds=seconds, carry=True)
    rate = updates_per_call / per_call
    flop_note = f"; {flops / 1e9:.2f} GFLOP per update, {flops * rate / 1e9:.1f} GFLOP/s" if flops else ""
    return {"rate": rate, "unit": "updates/s", "compile_s": compile_s, "flops": flops,
            "note": f"{describe_agent_input(spec, config.frame_stack, config.fusion)}; "
                    f"compile: scan of {updates_per_call} update(s){flop_note}"}


UPDATE_PARTS = ("augment", "critic", "actor", "target")  # drqv2.update's parts, in its order


def update_part(state, data, key, step, part: str):
    """(function, args) of one part of `drqv2.update` on the inputs that part sees there:
    augment (the shift of obs and next obs), critic (`update_critic`: the target from next obs,
    encoder and critic forward and backward, Adam), actor (`update_actor` on detached features),
    target (`update_target`, the critic's moving average)."""
    from vtjax.agents import drqv2

    if part not in UPDATE_PARTS:
        raise ValueError(f"unknown update part {part!r}; valid: {', '.join(UPDATE_PARTS)}")
    config = state.config
    k_obs, k_next, k_critic, k_actor = jax.random.split(key, 4)
    if part == "augment":
        return (lambda d, k1, k2: (drqv2.augment(k1, d["obs"], config), drqv2.augment(k2, d["next_obs"], config)),
                (data, k_obs, k_next))
    aug = {**data, "obs": drqv2.augment(k_obs, data["obs"], config),
           "next_obs": drqv2.augment(k_next, data["next_obs"], config)}
    if part == "critic":
        return (lambda s, b, k: drqv2.update_critic(s, b, k, step)), (state, aug, k_critic)
    if part == "actor":
        shape = jax.eval_shape(lambda s, b, k: drqv2.update_critic(s, b, k, step)[1], state, aug, k_critic)
        features = jax.random.normal(jax.random.key(2), shape.shape, shape.dtype)
        return (lambda s, f, k: drqv2.update_actor(s, f, k, step)), (state, features, k_actor)
    return drqv2.update_target, (state,)


def bench_update_part(config_name: str, batch: int, size: int, part: str, seconds: float) -> dict:
    """One part of the DrQ-v2 update alone (`update_part`): ms per call and its FLOPs."""
    _, _, state, data = update_inputs(config_name, batch, size)
    fn, args = update_part(state, data, jax.random.key(1), jnp.int32(100_000), part)
    try:
        cost = jax.jit(fn).lower(*args).cost_analysis()
        cost = cost[0] if isinstance(cost, list) else cost
        flops = float(cost["flops"]) if cost and cost.get("flops") else None
    except Exception:  # noqa: BLE001 - not every backend implements it
        flops = None
    compile_s, per_call = timed(jax.jit(fn), *args, seconds=seconds)
    return {"rate": 1.0 / per_call, "unit": "calls/s", "compile_s": compile_s, "flops": flops, "part": part,
            "config": config_name,
            "note": f"{1e3 * per_call:.1f} ms per call" + (f"; {flops / 1e9:.2f} GFLOP, {flops / per_call / 1e9:.1f} GFLOP/s"
                                                          if flops else "")}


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
    import torch
    import torch_drqv2  # beside this package in experiments/tools/, which is on the path as bench is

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
    calls, elapsed = repeat(lambda: [agent.update(data) for _ in range(updates_per_call)], seconds)
    return {"rate": calls * updates_per_call / elapsed, "unit": "updates/s", "compile_s": None,
            "note": f"torch {torch.__version__} eager, {torch.get_num_threads()} threads; "
                    f"first update {first_s:.2f} s"}


def run(runner, args) -> None:
    have_torch, torch_msg = torch_available()
    size, secs = args.image_size, args.seconds
    n = 256 if args.quick else MATMUL_SIDE
    runner.run("agent", f"agent matmul float32 {n}", n, bench_matmul, n, 8, secs)
    for name in args.agent_configs:
        for b in args.agent_batches:
            runner.run("agent", f"agent flax {name} {size}px", b, bench_agent_update, name, b, size,
                       args.updates_per_call, secs)
            for part in UPDATE_PARTS if args.agent_parts else ():
                runner.run("agent", f"agent part {part} {name} {size}px", b, bench_update_part, name, b, size, part,
                           secs)
            label = f"agent torch {name} {size}px"
            if have_torch:
                runner.run("agent", label, b, bench_torch_update, name, b, size, args.updates_per_call, secs,
                           args.torch_threads)
            else:
                runner.run("agent", label, b, lambda: {"rate": None, "status": "skipped", "unit": "updates/s",
                                                       "note": torch_msg})
