"""DrQ-v2-family agents with multimodal (camera, tactile, proprio) encoders.

    from vtjax import agents
    from vtjax.config import make_config
    config = make_config("mp_drqv2_tac_gate")
    state = agents.drqv2.init(key, config, obs_spec, action_size)
    buffer = agents.replay.init(obs_spec, action_size, num_envs, config.replay_capacity,
                                config.frame_stack, config.nstep, config.discount)

AgentConfig, the variants and `validate` live in `vtjax.config`. Modules: `networks`
(Encoder, Actor, Critic, fusion), `gate` (tactile_gate), `augment` (random_shift, camera_dropout), `frame_stack`, `replay`,
`drqv2` (init, act, update).
"""

from vtjax.agents import augment, drqv2, frame_stack, networks, replay
from vtjax.agents.augment import camera_dropout, random_shift
from vtjax.agents.drqv2 import AgentState
from vtjax.agents.gate import tactile_gate

__all__ = [
    "AgentState",
    "augment",
    "camera_dropout",
    "drqv2",
    "frame_stack",
    "networks",
    "random_shift",
    "replay",
    "tactile_gate",
]
