"""gpu_probe.py's seed layouts compute the same updates (a toy update; the probe times them on a GPU)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from .conftest import call, load_script

probe = load_script("gpu_probe")


def _toy_update(agent, key):
    return jax.tree.map(lambda x: 0.5 * x + jax.random.normal(key, x.shape), agent)


def test_seed_map_update_equals_vmap_of_the_same_update():
    agents = {"w": jnp.arange(6.0).reshape(2, 3), "b": jnp.ones((2, 1))}
    keys = jax.random.split(jax.random.key(1), 2)
    got = jax.jit(lambda a, k: probe._seed_map_update(_toy_update, a, k))(agents, keys)
    want = jax.vmap(_toy_update)(agents, keys)
    for name in agents:
        np.testing.assert_allclose(np.asarray(got[name]), np.asarray(want[name]), rtol=1e-6)
    assert not np.allclose(np.asarray(got["w"][0]), np.asarray(got["w"][1]))  # each seed its own key


@pytest.mark.parametrize("skip", ["env", "env,update"])
def test_unknown_layout_is_refused(tmp_path, skip):
    rc, _, err = call(probe.main, ["--out", tmp_path / "p.jsonl", "--skip", skip, "--layouts", "one,pmap"])
    assert rc == 2 and "unknown --layouts 'one,pmap'" in err and "seed_map" in err
    assert not (tmp_path / "p.jsonl").exists()
