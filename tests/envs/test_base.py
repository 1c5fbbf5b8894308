"""Env.reset / Env.step: MJX physics against C MuJoCo, batching, auto-reset, determinism."""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import vtjax
from vtjax.envs import panda, scenes
from vtjax.envs.scripted import scripted_policy


def _c_model(env, sys):
    """A C MuJoCo copy of env.mj_model with this episode's randomised fields written in."""
    m = copy.deepcopy(env.mj_model)
    for field, value in sys.items():
        getattr(m, field)[...] = np.asarray(value)
    return m


def _c_data(m, data):
    """C MuJoCo data in the state of one env's mjx.Data (its positions, velocities, mocap bodies,
    controls and active equalities), forwarded."""
    d = mujoco.MjData(m)
    for field in ("qpos", "qvel", "mocap_pos", "mocap_quat", "ctrl", "eq_active"):
        getattr(d, field)[:] = np.asarray(getattr(data, field))
    mujoco.mj_forward(m, d)
    return d


def test_mjx_matches_c_mujoco(compiled):
    """Same initial state, same per-substep controls: MJX and mj_step give the same trajectory."""
    env = compiled.env
    # The first env of the fixture's batched reset: no unbatched reset program to compile.
    state = jax.tree.map(lambda x: x[0], compiled.reset(compiled.keys(seed=3)))
    rng = np.random.default_rng(0)
    m = _c_model(env, state.info["sys"])
    d = _c_data(m, state.data)
    data = state.data
    max_err = 0.0
    for _ in range(4):
        action = jnp.asarray(rng.uniform(-1, 1, env.action_size), jnp.float32)
        data, ctrls = compiled.physics_step(state.info["sys"], data, action, state.info["q_home"])
        for ctrl in np.asarray(ctrls):
            d.ctrl[:] = ctrl
            mujoco.mj_step(m, d)
        err = np.max(np.abs(np.asarray(data.qpos) - d.qpos))
        max_err = max(max_err, err)
    # float32 MJX against float64 C over 40 substeps of a moving arm.
    assert max_err < 2e-3, max_err
    assert np.abs(np.asarray(data.qpos) - d.qpos)[:7].max() < 2e-3


def test_contact_cap_keeps_every_contact_of_a_scripted_episode(compiled):
    """MJX keeps a scene's deepest `max_contact_points` contacts where the scene sets it (all its
    candidate contacts elsewhere). Along the task's scripted episode, C MuJoCo (every contact)
    never counts more, and from each synced state one control step of MJX follows C's."""
    env = compiled.env
    policy = jax.jit(jax.vmap(scripted_policy(env)))
    s = compiled.reset(compiled.keys(seed=7))
    m = _c_model(env, jax.tree.map(lambda x: x[0], s.info["sys"]))
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, "max_contact_points")
    slots = s.data._impl.contact.dist.shape[-1]
    if env.name in scenes.MAX_CONTACT_POINTS:
        assert slots == int(m.numeric_data[m.numeric_adr[i]]) == scenes.MAX_CONTACT_POINTS[env.name]
    else:
        assert i < 0
    most, errors = 0, []
    for t in range(100):
        a = policy(s)
        if t % 4 == 0:
            one = jax.tree.map(lambda x: x[0], s)
            d = _c_data(m, one.data)
            data, ctrls = compiled.physics_step(one.info["sys"], one.data, a[0], one.info["q_home"])
            for ctrl in np.asarray(ctrls):
                d.ctrl[:] = ctrl
                mujoco.mj_step(m, d)
                most = max(most, d.ncon)
            errors.append(np.max(np.abs(np.asarray(data.qpos) - d.qpos)))
        s = compiled.step(s, a)
    assert float(s.metrics["success_any"][0]) == 1.0 and most >= 2  # it solved the task, in contact
    assert most <= slots, (most, slots)
    # float32 MJX against float64 C, one control step from the same state, in and out of contact.
    assert max(errors) < 0.05 and np.median(errors) < 2e-3, errors


# TactileLift has the most contact pairs; the other two run in the --full tier.
@pytest.mark.parametrize("task", [t if t == "tactile_lift" else pytest.param(t, marks=pytest.mark.slow)
                                  for t in vtjax.TASKS])
def test_reset_reads_what_a_full_forward_gives_and_steps_the_same(compiled_by_task, task):
    """A reset skips collision and the solve (base.reset_forward): every field an observation, a
    reward or the OSC reads equals mjx.forward's, and steps from either state are the same. To
    float32 rounding: the two are different programs; a skipped field read by a step would differ
    by far more."""
    c = compiled_by_task(task)
    forward = jax.jit(jax.vmap(lambda sys, d: mjx.forward(c.env.model_with(sys), d)))
    state = c.reset(c.keys(seed=5))
    full = forward(state.info["sys"], state.data)
    for field in ("xpos", "xmat", "xanchor", "xaxis", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat",
                  "cam_xpos", "cam_xmat", "qfrc_bias"):
        np.testing.assert_allclose(getattr(state.data, field), getattr(full, field), rtol=1e-5, atol=1e-6,
                                   err_msg=field)
    # A reset has no contacts; what reads them (the pad flag, the reward terms) reads the same from
    # a full forward's, whose pads touch nothing at a reset: here and over more resets.
    for seed in range(5, 9):
        s = state if seed == 5 else c.reset(c.keys(seed=seed))
        f = full if seed == 5 else forward(s.info["sys"], s.data)
        assert not np.any(np.asarray(s.data._impl.contact.dist) < 0)
        pads = np.asarray(jax.vmap(c.env.pad_contact)(f))
        assert not pads.any() and not np.asarray(s.info["contact"]).any()
        for name, value in jax.vmap(c.env.reward_terms)(f).items():
            np.testing.assert_allclose(s.metrics[f"reward/{name}"], value, rtol=1e-5, atol=1e-6, err_msg=name)
    for field in ("cinert", "crb", "qLD"):  # the mass matrix and its factor (the OSC's)
        np.testing.assert_allclose(getattr(state.data._impl, field), getattr(full._impl, field), rtol=1e-5,
                                   atol=1e-6, err_msg=field)
    actions = jax.random.uniform(jax.random.key(1), (state.reward.shape[0], c.env.action_size), minval=-1, maxval=1)
    a, b = state, state.replace(data=full)
    for _ in range(3):
        a, b = c.step(a, actions), c.step(b, actions)
    # atol: a resting cube's velocities are the solver's float32 noise, about 1e-5 m/s.
    for x, y in zip(jax.tree.leaves((a.obs, a.reward, a.metrics, a.data.qpos, a.data.qvel)),
                    jax.tree.leaves((b.obs, b.reward, b.metrics, b.data.qpos, b.data.qvel))):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-4)


def test_batched_reset_shapes_and_dtypes(compiled):
    env = compiled.env
    state = compiled.reset(compiled.keys())
    n_prop = 18 if env.name == "tactile_lift" else 14
    assert state.obs["proprio"].shape == (4, n_prop)
    assert state.obs["proprio"].dtype == jnp.float32
    assert state.reward.shape == (4,) and state.done.dtype == jnp.bool_
    assert np.all(np.isfinite(np.asarray(state.obs["proprio"])))
    # The robot starts at robosuite's init_qpos with std 0.02 noise.
    q = np.asarray(state.data.qpos[:, :7])
    assert np.all(np.abs(q - panda.INIT_QPOS) < 0.1)
    assert np.std(q - panda.INIT_QPOS) == pytest.approx(0.02, abs=0.012)


def test_identical_keys_identical_states_and_distinct_keys_differ(compiled):
    keys = compiled.keys(seed=1)
    same = jnp.stack([keys[0], keys[0], keys[1], keys[2]])
    s = compiled.reset(same)
    s = compiled.step(s, jnp.zeros((4, compiled.env.action_size)))
    qpos = np.asarray(s.data.qpos)
    np.testing.assert_array_equal(qpos[0], qpos[1])
    assert not np.allclose(qpos[0], qpos[2])


def test_step_is_finite_and_counts(compiled):
    env = compiled.env
    s = compiled.reset(compiled.keys(seed=2))
    a = jax.random.uniform(jax.random.key(0), (4, env.action_size), minval=-1, maxval=1)
    s = compiled.step(s, a)
    assert np.all(np.asarray(s.info["step"]) == 1)
    assert np.all(np.isfinite(np.asarray(s.reward)))
    assert np.all(np.asarray(s.reward) >= 0) and np.all(np.asarray(s.reward) <= 1.0)
    # The task's reward terms are reported by name; short of success they sum to the reward.
    terms = {k: np.asarray(v) for k, v in s.metrics.items() if k.startswith("reward/")}
    assert set(terms) == {f"reward/{k}" for k in {"tactile_reach": ("reach",), "door": ("reach", "turn"),
                                                  "tactile_lift": ("reach", "grasp")}[env.name]}
    short = np.asarray(s.metrics["success"]) == 0
    np.testing.assert_allclose(np.asarray(s.reward)[short], sum(terms.values())[short], rtol=1e-6)


def test_auto_reset_at_horizon_keeps_episode_metrics(compiled):
    """The horizon's last step is done, the state is a fresh episode, metrics keep the return."""
    env = compiled.env
    s = compiled.reset(compiled.keys(seed=4))
    rewards = []
    for t in range(env.horizon):
        s = compiled.step(s, jnp.zeros((4, env.action_size)))
        rewards.append(np.asarray(s.reward))
        assert bool(np.all(np.asarray(s.done))) == (t == env.horizon - 1)
    np.testing.assert_allclose(np.asarray(s.metrics["episode_return"]), np.sum(rewards, 0), rtol=1e-5)
    assert np.all(np.asarray(s.metrics["return"]) == 0)
    assert np.all(np.asarray(s.metrics["episodes"]) == 1)
    assert np.all(np.asarray(s.info["step"]) == 0)
    q = np.asarray(s.data.qpos[:, :7])
    assert np.all(np.abs(q - panda.INIT_QPOS) < 0.1)
    assert np.all(np.abs(np.asarray(s.data.qvel)) < 1e-6)


def test_batch_step_equals_vmapped_step_across_a_reset(compiled_by_task):
    """batch_step (lax.select auto-reset) against vmap(step) (lax.cond), across the horizon's reset.

    The vmapped reset and step are the `compiled` fixture's own door programs (batch 4), so only
    batch_step compiles.
    """
    c = compiled_by_task("door")
    env = c.env
    h = env.horizon
    batch_step = jax.jit(env.batch_step)
    actions = jax.random.uniform(jax.random.key(6), (h + 1, 4, env.action_size), minval=-1, maxval=1)

    def seen(s):  # what an agent sees, then the episode bookkeeping
        return (s.obs, s.info["final_obs"], s.reward, s.data.qpos, s.data.qvel), (s.done, s.info["step"],
                                                                                    s.metrics["episodes"])

    # Both step the same state each time, so chaotic drift over the horizon does not add up.
    sa = c.reset(c.keys(seed=5))
    a, b = [], []
    for act in actions:
        sa, sb = c.step(sa, act), batch_step(sa, act)
        a.append(seen(sa))
        b.append(seen(sb))
    (a_obs, a_books), (b_obs, b_books) = (jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *t)
                                          for t in (a, b))
    done = a_books[0]
    assert done[h - 1].all() and not done[:h - 1].any() and not done[h].any()
    # Same computation compiled differently (lax.cond vs select): what an agent sees agrees to
    # float32 round-off, the episode bookkeeping exactly.
    for x, y in zip(jax.tree_util.tree_leaves(a_obs), jax.tree_util.tree_leaves(b_obs)):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-4)
    for x, y in zip(jax.tree_util.tree_leaves(a_books), jax.tree_util.tree_leaves(b_books)):
        np.testing.assert_array_equal(x, y)
    # The final observation of the finished episode is kept for the replay.
    assert not np.allclose(a_obs[1]["proprio"][h - 1], a_obs[0]["proprio"][h - 1])


@pytest.mark.slow
def test_batch_step_renders_last_and_fresh_observations_like_the_vmapped_step():
    """Every sensor, episodes ending at different steps: batch_step's one compiled render loop
    (the step's last observations, then the fresh episodes') against vmap(step)."""
    env = vtjax.make("tactile_reach", sensors=("camera", "tactile", "proprio"), image_size=16, horizon=3)
    reset, step, batch_step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step)), jax.jit(env.batch_step)
    s = reset(jax.random.split(jax.random.key(3), 3))
    s = s.replace(info=dict(s.info, step=jnp.array([0, 1, 2], jnp.int32)))  # one env done at each step
    for t in range(4):
        act = jax.random.uniform(jax.random.key(t), (3, env.action_size), minval=-1, maxval=1)
        a, b = step(s, act), batch_step(s, act)
        assert np.asarray(a.done).tolist() == [t % 3 == 2, t % 3 == 1, t % 3 == 0]
        for x, y in zip(jax.tree.leaves((a.obs, a.info["final_obs"], a.info["contact"], a.info["final_contact"],
                                         a.data.qpos, a.metrics)),
                        jax.tree.leaves((b.obs, b.info["final_obs"], b.info["contact"], b.info["final_contact"],
                                         b.data.qpos, b.metrics))):
            x, y = np.asarray(x), np.asarray(y)
            if x.dtype == np.uint8:  # pixels: float32 round-off may tip one across a level
                assert np.abs(x.astype(int) - y).max() <= 1 and np.mean(x != y) < 0.01
            else:
                np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)
        s = a
