"""vtjax.runs.policy.save_policy / load_policy: the encoder and actor of an agent in one .npz."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vtjax
from vtjax.agents import drqv2, frame_stack
from vtjax.config import from_dict, make_config, validate
from vtjax.runs import checkpoint as ckpt
from vtjax.runs import policy

from agents.conftest import ACTION_SIZE, frame_spec, random_batch


def _template(spec, variant="mp_drqv2_tac_gate"):
    config = make_config(variant)
    return jax.eval_shape(lambda key: drqv2.init(key, config, spec, ACTION_SIZE), jax.random.key(0))


def test_round_trip_keeps_the_policy_and_drops_the_rest(gated_state, tiny_spec, tmp_path):
    path = tmp_path / ckpt.POLICY_FILE
    policy.save_policy(path, gated_state, step=1234)
    agent, step = policy.load_policy(path, _template(tiny_spec))
    assert step == 1234
    assert agent.critic_target == {} and agent.opt_state == {} and set(agent.params) == {"encoder", "actor"}
    assert jax.tree.structure(agent) == jax.tree.structure(drqv2.policy_only(gated_state))
    assert agent.config == gated_state.config and agent.action_size == gated_state.action_size
    for net in ("encoder", "actor"):
        jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)),
                     agent.params[net], gated_state.params[net])
    # what evaluation does with it: the same mean actions as the whole agent
    obs = random_batch(3, tiny_spec)["obs"]
    act = jax.jit(lambda a, o: drqv2.act(a, o, 0, jax.random.key(1), eval_mode=True))
    np.testing.assert_array_equal(np.asarray(act(agent, obs)), np.asarray(act(gated_state, obs)))
    # and the file is a fraction of the agent: no critic, target critic or Adam moments
    whole = sum(x.nbytes for x in jax.tree.leaves(gated_state))
    assert path.stat().st_size < 0.5 * whole


def test_a_policy_of_another_image_size_is_refused(gated_state, tmp_path):
    path = tmp_path / ckpt.POLICY_FILE
    policy.save_policy(path, gated_state, step=1)
    with pytest.raises(ckpt.CheckpointError, match="image size"):
        policy.load_policy(path, _template(frame_spec(size=32)))


def test_a_policy_of_other_sensors_is_refused(gated_state, tmp_path):
    path = tmp_path / ckpt.POLICY_FILE
    policy.save_policy(path, gated_state, step=1)
    with pytest.raises(ckpt.CheckpointError, match="another variant"):
        policy.load_policy(path, _template(frame_spec(("camera", "proprio")), "mp_drqv2"))


def test_missing_truncated_or_flipped_files_raise_checkpoint_error(gated_state, tiny_spec, tmp_path):
    template = _template(tiny_spec)
    with pytest.raises(ckpt.CheckpointError, match="no policy file"):
        policy.load_policy(tmp_path / "absent.npz", template)
    path = tmp_path / ckpt.POLICY_FILE
    policy.save_policy(path, gated_state, step=1)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ckpt.CheckpointError, match="cannot read policy file"):
        policy.load_policy(path, template)
    flipped = bytearray(data)
    flipped[len(flipped) // 2] ^= 0xFF  # inside an array's bytes: the zip member's CRC-32 no longer matches
    path.write_bytes(bytes(flipped))
    with pytest.raises(ckpt.CheckpointError, match="CRC"):
        policy.load_policy(path, template)


def test_a_save_cut_short_leaves_the_previous_policy(gated_state, tiny_spec, tmp_path, monkeypatch):
    path = tmp_path / ckpt.POLICY_FILE
    policy.save_policy(path, gated_state, step=1)

    def dies_mid_write(f, **arrays):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", dies_mid_write)
    with pytest.raises(OSError, match="disk full"):
        policy.save_policy(path, gated_state, step=2)
    monkeypatch.undo()
    assert policy.load_policy(path, _template(tiny_spec))[1] == 1


RESULTS = pathlib.Path(__file__).resolve().parents[2] / "experiments" / "results"


@pytest.mark.parametrize("task", ["tactile_reach", "door", "tactile_lift"])
def test_the_committed_state_runs_policies_still_load(task):
    """A run folder written by an earlier vtjax: its config.json parses and its policy.npz fits
    the agent that config builds today."""
    folder = RESULTS / task / "state"
    record = ckpt.read_run_config(folder)
    cfg = from_dict(record["config"])
    validate(cfg)
    assert cfg.task == task and cfg.agent.variant == "state_drqv2" and record["seeds"] == [0, 1, 2]
    env = vtjax.make(task, sensors=cfg.sensors, horizon=cfg.horizon)
    spec = {**env.observation_spec, "contact": jax.ShapeDtypeStruct((), jnp.bool_)}
    template = jax.eval_shape(lambda key: drqv2.init(key, cfg.agent, spec, env.action_size), jax.random.key(0))
    seed_folder = folder / "seed_0"
    agent, step = policy.load_policy(seed_folder / ckpt.POLICY_FILE, template)
    assert step == json.loads((seed_folder / "eval.json").read_text())["step"]
    frame = {k: jnp.zeros((2, *v.shape), v.dtype) for k, v in spec.items()}
    obs = frame_stack.stack_frames(frame_stack.init(frame, cfg.agent.frame_stack))
    action = np.asarray(drqv2.act(agent, obs, 0, jax.random.key(1), eval_mode=True))
    assert action.shape == (2, env.action_size) and np.all(np.abs(action) <= 1.0)
