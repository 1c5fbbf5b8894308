"""A PyTorch DrQ-v2 update: the CPU baseline of `experiments/tools/benchmark.py --only agent`.

Written for this benchmark from DrQ-v2's published definitions (Yarats et al., 2021,
"Mastering Visual Continuous Control: Improved Data-Augmented Reinforcement Learning"):

* encoder: 4 convolutions of 32 channels, 3 x 3, strides 2, 1, 1, 1, ReLU, on obs / 255 - 0.5,
    flattened (84 x 84 -> 32 x 35 x 35 = 39,200 features); one encoder per image modality
    ("multipath", camera + tactile) or one over the channel-stacked images ("singlepath"),
    the stacked proprio vector appended to the image features, as vtjax's MultimodalEncoder;
* actor: trunk Linear(repr, 50) + LayerNorm + tanh, then 1024-1024 ReLU MLP, tanh mean;
* twin critic: the same trunk, then two 1024-1024 ReLU heads on [trunk, action];
* Adam (lr 1e-4) for encoder, actor and critic; one update = random shift of obs and next_obs
    (replicate pad 4, then a bilinear `grid_sample` on a pixel-aligned grid, as DrQ-v2 does),
    encoder + critic step on the n-step TD loss against min of the target critic at a
    clipped-noise next action, actor step on detached features, target critic soft update
    with tau 0.01. Orthogonal init (ReLU gain for convolutions), zero biases.

Only torch is imported (CPU build: ``pip install torch==2.13.0`` or ``pip install -e .[bench]``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

ACTION_EPS = 1e-6


def weight_init(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight.data)
        module.bias.data.fill_(0.0)
    elif isinstance(module, nn.Conv2d):
        nn.init.orthogonal_(module.weight.data, nn.init.calculate_gain("relu"))
        module.bias.data.fill_(0.0)


def conv_output_size(size: int) -> int:
    return (size - 3) // 2 + 1 - 6


class ConvEncoder(nn.Module):
    def __init__(self, channels: int, size: int):
        super().__init__()
        layers, c = [], channels
        for stride in (2, 1, 1, 1):
            layers += [nn.Conv2d(c, 32, 3, stride=stride), nn.ReLU()]
            c = 32
        self.convs = nn.Sequential(*layers)
        self.repr_dim = 32 * conv_output_size(size) ** 2
        self.apply(weight_init)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images / 255.0 - 0.5
        return self.convs(x).flatten(1)


class MultimodalEncoder(nn.Module):
    """images: name -> [B, C, H, W] float (already augmented); proprio [B, P] appended."""

    def __init__(self, image_channels: dict[str, int], size: int, proprio_dim: int):
        super().__init__()
        self.names = tuple(image_channels)
        self.encoders = nn.ModuleDict({k: ConvEncoder(c, size) for k, c in image_channels.items()})
        self.repr_dim = sum(e.repr_dim for e in self.encoders.values()) + proprio_dim

    def forward(self, images: dict, proprio: torch.Tensor | None) -> torch.Tensor:
        parts = [self.encoders[k](images[k]) for k in self.names]
        if proprio is not None:
            parts.append(proprio)
        return torch.cat(parts, dim=-1)


def trunk(repr_dim: int, feature_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(repr_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


def mlp(inputs: int, hidden: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, outputs))


class Actor(nn.Module):
    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int):
        super().__init__()
        self.trunk = trunk(repr_dim, feature_dim)
        self.policy = mlp(feature_dim, hidden_dim, action_dim)
        self.apply(weight_init)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.policy(self.trunk(features)))


class Critic(nn.Module):
    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int):
        super().__init__()
        self.trunk = trunk(repr_dim, feature_dim)
        self.q1 = mlp(feature_dim + action_dim, hidden_dim, 1)
        self.q2 = mlp(feature_dim + action_dim, hidden_dim, 1)
        self.apply(weight_init)

    def forward(self, features: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = torch.cat([self.trunk(features), action], dim=-1)
        return self.q1(h), self.q2(h)


def sample_action(mu: torch.Tensor, std: float, clip: float | None) -> torch.Tensor:
    """Truncated-normal sample: mu + clip(std * eps), clamped into (-1, 1) straight-through."""
    noise = torch.randn_like(mu) * std
    if clip is not None:
        noise = noise.clamp(-clip, clip)
    x = mu + noise
    return x - x.detach() + x.clamp(-1.0 + ACTION_EPS, 1.0 - ACTION_EPS).detach()


def random_shift(images: torch.Tensor, pad: int = 4) -> torch.Tensor:
    """Random integer shift in [-pad, pad] per sample: replicate pad, pixel-aligned grid_sample."""
    n, _, h, w = images.shape
    assert h == w, "square images"
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    eps = 1.0 / (h + 2 * pad)
    arange = torch.linspace(-1.0 + eps, 1.0 - eps, h + 2 * pad, device=images.device, dtype=images.dtype)[:h]
    arange = arange.unsqueeze(0).repeat(h, 1).unsqueeze(2)
    base_grid = torch.cat([arange, arange.transpose(1, 0)], dim=2).unsqueeze(0).repeat(n, 1, 1, 1)
    shift = torch.randint(0, 2 * pad + 1, size=(n, 1, 1, 2), device=images.device, dtype=images.dtype)
    shift *= 2.0 / (h + 2 * pad)
    return F.grid_sample(padded, base_grid + shift, padding_mode="zeros", align_corners=False)


class DrQV2:
    """Encoder(s), actor, twin critic and target critic with their Adam optimisers.

    `image_channels` names each encoder's input (e.g. {"camera": 9, "tactile": 3}, or
    {"singlepath": 12} for camera and tactile stacked on the channel axis).
    """

    def __init__(self, image_channels: dict[str, int], size: int, proprio_dim: int, action_dim: int,
                 feature_dim: int = 50, hidden_dim: int = 1024, lr: float = 1e-4, tau: float = 0.01,
                 stddev: float = 0.2, stddev_clip: float = 0.3, shift_pad: int = 4, singlepath: bool = False):
        self.singlepath = singlepath
        self.encoder = MultimodalEncoder(image_channels, size, proprio_dim)
        self.actor = Actor(self.encoder.repr_dim, action_dim, feature_dim, hidden_dim)
        self.critic = Critic(self.encoder.repr_dim, action_dim, feature_dim, hidden_dim)
        self.critic_target = Critic(self.encoder.repr_dim, action_dim, feature_dim, hidden_dim)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.encoder_opt = torch.optim.Adam(self.encoder.parameters(), lr=lr)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=lr)
        self.tau, self.stddev, self.stddev_clip, self.shift_pad = tau, stddev, stddev_clip, shift_pad

    def augment(self, obs: dict) -> dict:
        """uint8 images -> float, shifted; multipath shifts each modality independently."""
        if self.singlepath:
            images = {"singlepath": random_shift(torch.cat([obs["camera"], obs["tactile"]], 1).float(), self.shift_pad)}
        else:
            images = {k: random_shift(obs[k].float(), self.shift_pad) for k in self.encoder.names}
        return images

    def update(self, batch: dict) -> dict:
        obs, next_obs = batch["obs"], batch["next_obs"]
        features = self.encoder(self.augment(obs), obs.get("proprio"))
        with torch.no_grad():
            next_features = self.encoder(self.augment(next_obs), next_obs.get("proprio"))
        critic_loss = self.update_critic(features, batch["action"], batch["reward"], batch["discount"], next_features)
        actor_loss = self.update_actor(features.detach())
        with torch.no_grad():
            for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                tp.data.lerp_(p.data, self.tau)
        return {"critic_loss": critic_loss, "actor_loss": actor_loss}

    def update_critic(self, features, action, reward, discount, next_features) -> float:
        with torch.no_grad():
            next_action = sample_action(self.actor(next_features), self.stddev, self.stddev_clip)
            target_q1, target_q2 = self.critic_target(next_features, next_action)
            target_q = reward + discount * torch.min(target_q1, target_q2)
        q1, q2 = self.critic(features, action)
        loss = F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)
        self.encoder_opt.zero_grad(set_to_none=True)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        self.encoder_opt.step()
        return loss.item()

    def update_actor(self, features) -> float:
        action = sample_action(self.actor(features), self.stddev, self.stddev_clip)
        q1, q2 = self.critic(features, action)
        loss = -torch.min(q1, q2).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()
        return loss.item()


def random_batch(batch: int, image_channels: dict[str, int], size: int, proprio_dim: int, action_dim: int,
                 seed: int = 0) -> dict:
    """A replay-like batch: uint8 NCHW images per modality, float proprio, n-step reward/discount."""
    g = torch.Generator().manual_seed(seed)

    def obs():
        out = {k: torch.randint(0, 256, (batch, c, size, size), generator=g, dtype=torch.uint8)
               for k, c in image_channels.items()}
        if proprio_dim:
            out["proprio"] = torch.randn(batch, proprio_dim, generator=g)
        return out

    return {"obs": obs(), "next_obs": obs(),
            "action": torch.rand(batch, action_dim, generator=g) * 2 - 1,
            "reward": torch.rand(batch, 1, generator=g),
            "discount": torch.full((batch, 1), 0.99**3)}
