"""gpu_probe.py's seed layouts compute the same updates (a toy update; the probe times them on a
GPU); its env rows are benchmark.py's carried ones; it and gym_overhead.py time through
bench/common.py, with no clock code of their own."""

from __future__ import annotations

import ast

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from .conftest import ROOT, call, load_script

probe = load_script("gpu_probe")  # puts experiments/tools/ on the path for its sibling imports
from bench import common, envs  # noqa: E402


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


def _calls(path):
    return [ast.unparse(n.func) for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Call)]


@pytest.mark.parametrize("name", ["gpu_probe", "gym_overhead"])
def test_tool_times_through_bench_common_with_no_clock_of_its_own(name):
    path = ROOT / "experiments" / "tools" / f"{name}.py"
    tree = ast.parse(path.read_text())
    assert not [c for c in _calls(path) if c.split(".")[-1] in ("perf_counter", "time", "monotonic")], name
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert "time" not in imported, name
    assert any(isinstance(n, ast.ImportFrom) and (n.module or "").startswith("bench") for n in ast.walk(tree)), name


def test_env_rows_are_bench_envs_rows_marked_carried(monkeypatch):
    # The mapping on stand-ins (the real rows below, slow tier): each row is bench/envs.py's, in the probe's keys.
    seen = []

    def fake(kind):
        def bench(task, batch, seconds, *rest):
            seen.append((kind, task, batch, seconds, *rest))
            if rest and rest[0] == "tactile":
                raise MemoryError("out of memory (predicted)")
            return {"rate": 10.0 * batch, "unit": "u/s", "compile_s": 1.5, "note": "carried"}
        return bench

    monkeypatch.setattr(envs, "bench_physics", fake("physics"))
    monkeypatch.setattr(envs, "bench_render", fake("render"))
    monkeypatch.setattr(envs, "bench_full_env", fake("env"))
    rows = {r["what"]: r for r in probe.env_rows(2, size=16, seconds=0.0)}
    assert list(rows) == ["physics", "camera", "tactile", "env camera+tactile+proprio"]
    assert all(r["states"] == "carried" and r["batch"] == 2 and r["policy"] == "random" for r in rows.values())
    assert rows["physics"]["per_s"] == 20.0 and rows["physics"]["compile_s"] == 1.5 and "image_size" not in rows["physics"]
    assert rows["camera"]["image_size"] == 16 and rows["camera"]["unit"] == "u/s"
    assert rows["tactile"]["error"].startswith("MemoryError: out of memory") and "per_s" not in rows["tactile"]
    assert seen == [("physics", "tactile_reach", 2, 0.0, "random"),
                    ("render", "tactile_reach", 2, 0.0, "camera", 16, "random"),
                    ("render", "tactile_reach", 2, 0.0, "tactile", 16, "random"),
                    ("env", "tactile_reach", 2, 0.0, 16, "random")]


@pytest.mark.slow  # compiles the physics, render and full env programs of its own: minutes on 2 cores
def test_env_rows_run_on_cpu_with_carried_states():
    rows = {r["what"]: r for r in probe.env_rows(1, size=16, seconds=0.0)}
    assert list(rows) == ["physics", "camera", "tactile", "env camera+tactile+proprio"]
    for r in rows.values():
        assert "error" not in r, r
        assert r["states"] == "carried" and r["per_s"] > 0 and r["compile_s"] > 0 and r["batch"] == 1
    assert rows["physics"]["unit"] == rows["env camera+tactile+proprio"]["unit"] == "control steps/s"
    assert rows["camera"]["unit"] == "images/s" and rows["tactile"]["unit"] == "imprints/s"
    assert "carried" in rows["env camera+tactile+proprio"]["note"]
    assert "after 50 control steps" in rows["camera"]["note"]
    assert envs.trajectory_states.cache_info().currsize == 0  # the render rows' states are let go


def test_timing_carries_and_counts_calls():
    # bench/common.py's timing, which the probe's update, env-step and chunk rows go through.
    t = common.timing(lambda s, k: (s + k, s.sum()), jnp.zeros(3), 1.0, seconds=0.0, min_calls=3,
                      carry=lambda out: out[0])
    assert t.calls == 3 and t.per_call > 0 and t.compile_s > 0
    assert float(t.out[0][0]) == 4.0  # a warm-up call, then 3 timed, each from where the last ended
    assert common.timed(lambda x: x + 1, jnp.zeros(2), seconds=0.0, carry=True)[1] > 0
    assert common.repeat(lambda: None, 0.0, min_calls=4)[0] == 4
