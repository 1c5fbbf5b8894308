"""The physics, render and env sections: C MuJoCo and MJX control steps/s, camera images/s
and tactile imprints/s, and the full env's control steps/s, each along carried trajectories
under random or scripted actions."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco

import vtjax
from vtjax.envs import scripted

from bench.common import FULL_SENSORS, STEPS_PER_CALL, _call, _compile, repeat, timed

ENV_PREFIX = "env camera+tactile+proprio"  # the env section's rows
WARMUP_STEPS = 50  # control steps before timing: past an episode's start (arm at home, no contact)
WARMUP_CALLS = -(-WARMUP_STEPS // STEPS_PER_CALL)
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


def start(env, batch: int, reset=None) -> dict:
    """The carry of `rollout` at `reset` (default env.reset) of `batch` envs."""
    return {"states": _call(jax.vmap(reset or env.reset), jax.random.split(jax.random.key(0), batch)),
            "key": jax.random.key(1), "contacts": jnp.zeros((), jnp.float32)}


def prepare(run, carry: dict) -> tuple[object, float, dict]:
    """(compiled run, compile s, carry after WARMUP_CALLS untimed calls) of `run` from `carry`."""
    compiled, compile_s = _compile(run, carry)
    for _ in range(WARMUP_CALLS):
        carry = compiled(carry)
    return compiled, compile_s, jax.block_until_ready(carry)


def window(compiled, carry: dict, seconds: float) -> tuple[float, int, dict]:
    """(s per call, calls, carry) of `compiled` timed for `seconds` from `carry`, each call
    starting where the last ended; the returned carry's contacts count this window only."""
    state = {"carry": dict(carry, contacts=jnp.zeros((), jnp.float32))}

    def call():
        state["carry"] = jax.block_until_ready(compiled(state["carry"]))

    n, elapsed = repeat(call, seconds)
    return elapsed / n, n, state["carry"]


def timed_rollout(run, carry: dict, seconds: float) -> tuple[float, float, int, dict]:
    """(compile s, s per call, timed calls, carry) of `run` carried from call to call, after
    WARMUP_CALLS untimed calls; the returned carry's contacts count the timed calls only."""
    compiled, compile_s, carry = prepare(run, carry)
    per_call, calls, carry = window(compiled, carry, seconds)
    return compile_s, per_call, calls, carry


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
        carry = run(carry)[0]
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
    compile_s, dt = timed(lambda s: jax.lax.map(one, s), states, seconds=seconds)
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
    rounds, elapsed = repeat(lambda: [mujoco.mj_step(m, d) for _ in range(100)], seconds)  # rounds of 100 steps
    rate = 100 * rounds / elapsed
    return {"rate": rate / env.n_substeps, "unit": "control steps/s", "compile_s": 0.0,
            "note": f"{rate:,.0f} physics steps/s"}


def run_physics(runner, args) -> None:
    for task in args.tasks:
        runner.run("physics", f"C MuJoCo {task} (mj_step, no controller)", 1, bench_c_mujoco, task, args.seconds)
        for policy in args.policies:
            for b in args.batches:
                runner.run("physics", f"physics {task}, {policy}", b, bench_physics, task, b, args.seconds, policy)


def run_render(runner, args) -> None:
    for task in args.tasks:
        for policy in args.policies:
            for b in args.batches:
                for what in ("camera", "tactile"):
                    runner.run("render", f"{what} {args.image_size}px {task}, {policy}", b, bench_render, task, b,
                               args.seconds, what, args.image_size, policy)
    trajectory_states.cache_clear()  # its states would hold memory through the later sections


def run_env(runner, args) -> None:
    for task in args.tasks:
        for policy in args.policies:
            for b in args.batches:
                runner.run("env", f"{ENV_PREFIX} {args.image_size}px {task}, {policy}", b, bench_full_env, task, b,
                           args.seconds, args.image_size, policy)
