"""DrQ-v2 networks (Encoder, Actor, Critic) and the paper's multimodal fusion (Fig. 1).

Layouts are NHWC: an 84x84 camera stack of 3 RGB frames is uint8[B, 84, 84, 9]. Init follows
DrQ-v2's ``weight_init``: orthogonal weights (convolutions with the ReLU gain sqrt(2), linear
layers with gain 1) and zero biases; LayerNorm uses PyTorch's epsilon, 1e-5.

Fusion (`MultimodalEncoder`):

* ``multipath``: one `Encoder` per image modality (``camera``, ``tactile``); their features are
  concatenated. With ``tactile_gate`` the tactile features pass through `tactile_gate`.
* ``singlepath``: camera and tactile stacked on the channel axis into one `Encoder`
  (palm: 9 + 3 = 12 channels).

Proprio (choice): the raw stacked proprio vector is concatenated to the image features, so it
enters the actor's and the critic's own trunks (Linear -> LayerNorm -> tanh) like every other
feature. This adds no layer the paper does not show, and the trunk's LayerNorm bounds the
scale the proprio values bring in; a separate proprio MLP would be a new architecture choice.

Precision: `dtype` is the arithmetic of every convolution and linear layer (flax casts the
float32 parameters and inputs to it); features leave the encoder, and LayerNorm, tanh and
the Q values and actions leave every network, in float32, so losses and optimiser stay fp32.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from vtjax.config import VECTOR_SENSORS
from vtjax.agents.conv import conv2d
from vtjax.agents.gate import tactile_gate

CONV_INIT = nn.initializers.orthogonal(math.sqrt(2.0))  # ReLU gain
LINEAR_INIT = nn.initializers.orthogonal(1.0)
LAYER_NORM_EPS = 1e-5  # torch.nn.LayerNorm default


def _dense(features: int, dtype, name: str | None = None) -> nn.Dense:
    return nn.Dense(features, dtype=dtype, kernel_init=LINEAR_INIT, bias_init=nn.initializers.zeros, name=name)


def encoder_output_size(height: int, width: int) -> int:
    """Features of `Encoder` for an H x W input: 84 -> 41 -> 39 -> 37 -> 35, 32*35*35 = 39,200."""
    height, width = (height - 3) // 2 + 1, (width - 3) // 2 + 1
    return 32 * (height - 6) * (width - 6)


class Encoder(nn.Module):
    """DrQ-v2 conv encoder: images[..., H, W, C] (0..255) -> features[..., 32*h*w] (float32)."""

    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, images: jax.Array) -> jax.Array:
        x = images.astype(jnp.float32) / 255.0 - 0.5
        for i, stride in enumerate((2, 1, 1, 1)):
            x = nn.Conv(
                32,
                (3, 3),
                strides=stride,
                padding="VALID",
                dtype=self.dtype,
                kernel_init=CONV_INIT,
                bias_init=nn.initializers.zeros,
                conv_general_dilated=conv2d,  # gradient stays fast inside scans on CPU (conv.py)
                name=f"conv{i}",
            )(x)
            x = nn.relu(x)
        return x.reshape(x.shape[:-3] + (-1,)).astype(jnp.float32)


class MultimodalEncoder(nn.Module):
    """Stacked observation dict -> one feature vector (image features, then proprio and object
    state). With no image in `obs` it has no parameters: the state agent's "encoder"."""

    fusion: str = "multipath"
    tactile_gate: bool = False
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, obs: dict) -> jax.Array:
        parts = []
        if self.fusion == "singlepath":
            parts.append(Encoder(self.dtype, name="singlepath")(jnp.concatenate([obs["camera"], obs["tactile"]], axis=-1)))
        else:
            if "camera" in obs:
                parts.append(Encoder(self.dtype, name="camera")(obs["camera"]))
            if "tactile" in obs:
                features = Encoder(self.dtype, name="tactile")(obs["tactile"])
                if self.tactile_gate:
                    features = tactile_gate(features, obs["contact"])
                parts.append(features)
        for name in VECTOR_SENSORS:
            if name in obs:
                parts.append(obs[name].astype(jnp.float32))
        return jnp.concatenate(parts, axis=-1)


class Trunk(nn.Module):
    """DrQ-v2 trunk: Linear(feature_dim) -> LayerNorm -> tanh."""

    feature_dim: int = 50
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, features: jax.Array) -> jax.Array:
        h = _dense(self.feature_dim, self.dtype, name="linear")(features)
        return jnp.tanh(nn.LayerNorm(epsilon=LAYER_NORM_EPS, dtype=jnp.float32, name="norm")(h))


class Actor(nn.Module):
    """features -> mu[..., action_size] = tanh(MLP(trunk(features)))."""

    action_size: int
    feature_dim: int = 50
    hidden_dim: int = 1024
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, features: jax.Array) -> jax.Array:
        h = Trunk(self.feature_dim, self.dtype, name="trunk")(features)
        h = nn.relu(_dense(self.hidden_dim, self.dtype, name="policy0")(h))
        h = nn.relu(_dense(self.hidden_dim, self.dtype, name="policy1")(h))
        return jnp.tanh(_dense(self.action_size, self.dtype, name="policy2")(h).astype(jnp.float32))


class Critic(nn.Module):
    """(features, action) -> (q1, q2): twin Q heads on [trunk(features), action]."""

    feature_dim: int = 50
    hidden_dim: int = 1024
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, features: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = jnp.concatenate([Trunk(self.feature_dim, self.dtype, name="trunk")(features), action], axis=-1)
        qs = []
        for head in ("q1", "q2"):
            q = nn.relu(_dense(self.hidden_dim, self.dtype, name=f"{head}_0")(h))
            q = nn.relu(_dense(self.hidden_dim, self.dtype, name=f"{head}_1")(q))
            qs.append(_dense(1, self.dtype, name=f"{head}_2")(q)[..., 0].astype(jnp.float32))
        return qs[0], qs[1]
