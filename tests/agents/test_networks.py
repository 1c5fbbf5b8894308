"""Layer shapes and parameter counts against DrQ-v2's for 84x84 inputs (eval_shape only),
and DrQ-v2's initialisation on tiny inputs."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax.agents import drqv2
from vtjax.config import make_config
from vtjax.agents.networks import Encoder, encoder_output_size

A = 7  # Panda OSC pose + gripper
P = 14  # joint positions and velocities
CONV_REST = 3 * (3 * 3 * 32 * 32 + 32)  # conv1..conv3


def count(tree):
    return sum(math.prod(x.shape) for x in jax.tree.leaves(tree))


def abstract_agent(make_spec, variant, sensors, pads=1):
    spec = make_spec(sensors, size=84, pads=pads)
    if "proprio" in spec:
        spec["proprio"] = jax.ShapeDtypeStruct((P,), jnp.float32)
    return jax.eval_shape(lambda key: drqv2.init(key, make_config(variant), spec, A), jax.random.key(0))


def actor_params(features):
    trunk = features * 50 + 50 + 2 * 50  # Linear + LayerNorm(scale, bias)
    return trunk + (50 * 1024 + 1024) + (1024 * 1024 + 1024) + (1024 * A + A)


def critic_params(features):
    trunk = features * 50 + 50 + 2 * 50
    head = ((50 + A) * 1024 + 1024) + (1024 * 1024 + 1024) + (1024 + 1)
    return trunk + 2 * head


def test_encoder_maps_84x84_to_39200_features():
    out = jax.eval_shape(lambda: Encoder().init_with_output(jax.random.key(0), jnp.zeros((1, 84, 84, 9)))[0])
    assert out.shape == (1, 39_200) and encoder_output_size(84, 84) == 32 * 35 * 35


def test_camera_only_agent_has_drqv2s_exact_parameter_counts(make_spec):
    state = abstract_agent(make_spec, "mp_drqv2", ("camera",))
    encoder = state.params["encoder"]["params"]
    assert list(encoder) == ["camera"]
    assert encoder["camera"]["conv0"]["kernel"].shape == (3, 3, 9, 32)
    assert count(encoder) == (3 * 3 * 9 * 32 + 32) + CONV_REST
    assert state.params["actor"]["params"]["trunk"]["linear"]["kernel"].shape == (39_200, 50)
    assert count(state.params["actor"]) == actor_params(39_200)
    assert count(state.params["critic"]) == critic_params(39_200)
    assert jax.tree.map(lambda x: x.shape, state.critic_target) == jax.tree.map(lambda x: x.shape, state.params["critic"])


def test_multipath_has_one_encoder_per_image_and_concatenates_proprio(make_spec):
    state = abstract_agent(make_spec, "mp_drqv2", ("camera", "tactile", "proprio"), pads=2)
    encoder = state.params["encoder"]["params"]
    assert count(encoder["camera"]) == (3 * 3 * 9 * 32 + 32) + CONV_REST
    assert count(encoder["tactile"]) == (3 * 3 * 6 * 32 + 32) + CONV_REST  # gripper: 2 pads x 3 frames
    features = 2 * 39_200 + 3 * P
    assert count(state.params["actor"]) == actor_params(features)
    assert count(state.params["critic"]) == critic_params(features)


def test_singlepath_stacks_camera_and_palm_tactile_into_one_12_channel_encoder(make_spec):
    state = abstract_agent(make_spec, "sp_drqv2", ("camera", "tactile", "proprio"))
    encoder = state.params["encoder"]["params"]
    assert list(encoder) == ["singlepath"]
    assert encoder["singlepath"]["conv0"]["kernel"].shape == (3, 3, 12, 32)
    assert count(state.params["actor"]) == actor_params(39_200 + 3 * P)


@pytest.fixture(scope="module")
def tiny_params(gated_state):
    return gated_state.params


def test_weights_are_orthogonal_with_relu_gain_for_convs_and_unit_gain_for_linears(tiny_params):
    def gram(kernel):
        matrix = np.asarray(kernel).reshape(-1, kernel.shape[-1])
        if matrix.shape[0] < matrix.shape[1]:
            matrix = matrix.T
        return matrix.T @ matrix

    for name in ("conv0", "conv1", "conv3"):
        kernel = tiny_params["encoder"]["params"]["camera"][name]["kernel"]
        np.testing.assert_allclose(gram(kernel), 2.0 * np.eye(32), atol=1e-4)
    for kernel in (
        tiny_params["actor"]["params"]["trunk"]["linear"]["kernel"],
        tiny_params["actor"]["params"]["policy1"]["kernel"],
        tiny_params["critic"]["params"]["q2_0"]["kernel"],
    ):
        np.testing.assert_allclose(gram(kernel), np.eye(min(kernel.shape)), atol=1e-4)


def test_biases_start_at_zero(tiny_params):
    biases = [
        leaf
        for path, leaf in jax.tree_util.tree_leaves_with_path(tiny_params)
        if path[-1].key == "bias" and "norm" not in jax.tree_util.keystr(path)
    ]
    assert len(biases) > 10 and all(np.all(np.asarray(b) == 0) for b in biases)
