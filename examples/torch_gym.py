"""A ~50-line PyTorch actor-critic on a vtjax Gymnasium vector env (torch tensors in and out, through DLPack).

    python examples/torch_gym.py --task door --sensors camera,tactile,proprio --num-envs 8 --steps 50
"""

import argparse

import torch
import torch.nn as nn

import vtjax.gym


def encoder(space):
    """Flattens every observation: pixels scaled to [0, 1], proprio as is; returns (fn, width)."""
    width = sum(int(torch.tensor(s.shape).prod()) for s in space.values())
    return (lambda obs: torch.cat([(v.float() / 255 if v.dtype == torch.uint8 else v).flatten(1)
                                   for v in obs.values()], 1)), width


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="door")
    p.add_argument("--sensors", default="camera,tactile,proprio")
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--image-size", type=int, default=32)
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--steps", type=int, default=50)
    a = p.parse_args(argv)
    envs = vtjax.gym.make_vec(a.task, num_envs=a.num_envs, sensors=a.sensors, image_size=a.image_size,
                              horizon=a.horizon, output="torch")
    flat, width = encoder(envs.single_observation_space)
    act_dim = envs.single_action_space.shape[0]
    actor, critic = nn.Sequential(nn.Linear(width, 64), nn.Tanh(), nn.Linear(64, act_dim)), nn.Linear(width, 1)
    log_std = nn.Parameter(torch.full((act_dim,), -0.5))
    opt = torch.optim.Adam([*actor.parameters(), *critic.parameters(), log_std], lr=3e-4)
    obs, _ = envs.reset(seed=0)
    losses = []
    for _ in range(a.steps):
        x = flat(obs)
        dist = torch.distributions.Normal(actor(x), log_std.exp())
        action = dist.sample().clamp(-1, 1)
        obs, reward, terminated, truncated, info = envs.step(action)
        nxt = flat(obs).clone()
        for i, final in enumerate(info.get("final_obs", [])):  # bootstrap a truncation from its true last obs
            if final is not None:
                nxt[i] = flat({k: v[None] for k, v in final.items()})[0]
        with torch.no_grad():
            target = reward + 0.99 * (~terminated).float() * critic(nxt).squeeze(1)
        value = critic(x).squeeze(1)
        advantage = (target - value).detach()
        loss = (target - value).pow(2).mean() - (dist.log_prob(action).sum(1) * advantage).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    print(f"{a.steps} steps x {a.num_envs} envs, last loss {losses[-1]:.4f}")
    return losses


if __name__ == "__main__":
    main()
