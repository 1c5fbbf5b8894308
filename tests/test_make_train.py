"""make_train memoises its trainers: one config (any seed) gives the same compiled functions."""

import dataclasses

from vtjax.config import TrainConfig, make_config
from vtjax.train import make_train


def _cfg(**kw):
    agent = make_config("mp_drqv2", num_train_steps=40, batch_size=4, replay_capacity=64, hidden_dim=16)
    return TrainConfig(sensors=("camera", "proprio"), agent=agent, num_envs=2, horizon=8, image_size=16,
                       chunk_steps=4, **kw)


def test_the_same_config_reuses_the_compiled_functions_and_keeps_its_seed():
    a, b = make_train(_cfg(seed=0)), make_train(_cfg(seed=5))
    assert a.train_chunk is b.train_chunk and a.evaluate is b.evaluate and a.init is b.init
    assert (a.config.seed, b.config.seed) == (0, 5)


def test_another_config_gets_its_own_trainer():
    a = make_train(_cfg())
    b = make_train(dataclasses.replace(_cfg(), horizon=9))
    assert a.train_chunk is not b.train_chunk and b.config.horizon == 9
