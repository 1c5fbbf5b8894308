"""vtjax.checkpoint.save_policy / load_policy: the encoder and actor of an agent in one .npz."""

import jax
import numpy as np
import pytest

from vtjax import checkpoint as ckpt
from vtjax.agents import drqv2, make_config

from .conftest import ACTION_SIZE, frame_spec, random_batch


def _template(spec, variant="mp_drqv2_tac_gate"):
    config = make_config(variant)
    return jax.eval_shape(lambda key: drqv2.init(key, config, spec, ACTION_SIZE), jax.random.key(0))


def test_round_trip_keeps_the_policy_and_drops_the_rest(gated_state, tiny_spec, tmp_path):
    path = tmp_path / ckpt.POLICY_FILE
    ckpt.save_policy(path, gated_state, step=1234)
    agent, step = ckpt.load_policy(path, _template(tiny_spec))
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
    ckpt.save_policy(path, gated_state, step=1)
    with pytest.raises(ckpt.CheckpointError, match="image size"):
        ckpt.load_policy(path, _template(frame_spec(size=32)))


def test_a_policy_of_other_sensors_is_refused(gated_state, tmp_path):
    path = tmp_path / ckpt.POLICY_FILE
    ckpt.save_policy(path, gated_state, step=1)
    with pytest.raises(ckpt.CheckpointError, match="another variant"):
        ckpt.load_policy(path, _template(frame_spec(("camera", "proprio")), "mp_drqv2"))


def test_missing_truncated_or_flipped_files_raise_checkpoint_error(gated_state, tiny_spec, tmp_path):
    template = _template(tiny_spec)
    with pytest.raises(ckpt.CheckpointError, match="no policy file"):
        ckpt.load_policy(tmp_path / "absent.npz", template)
    path = tmp_path / ckpt.POLICY_FILE
    ckpt.save_policy(path, gated_state, step=1)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ckpt.CheckpointError, match="cannot read policy file"):
        ckpt.load_policy(path, template)
    flipped = bytearray(data)
    flipped[len(flipped) // 2] ^= 0xFF  # inside an array's bytes: the zip member's CRC-32 no longer matches
    path.write_bytes(bytes(flipped))
    with pytest.raises(ckpt.CheckpointError, match="CRC"):
        ckpt.load_policy(path, template)


def test_a_save_cut_short_leaves_the_previous_policy(gated_state, tiny_spec, tmp_path, monkeypatch):
    path = tmp_path / ckpt.POLICY_FILE
    ckpt.save_policy(path, gated_state, step=1)

    def dies_mid_write(f, **arrays):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", dies_mid_write)
    with pytest.raises(OSError, match="disk full"):
        ckpt.save_policy(path, gated_state, step=2)
    monkeypatch.undo()
    assert ckpt.load_policy(path, _template(tiny_spec))[1] == 1
