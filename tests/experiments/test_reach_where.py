"""experiments/tools/reach_where.py: bad input (quick), and (slow) the committed TactileReach
state teacher's episodes, whose success and return equal `vtjax.train.evaluate`'s on the same
episode keys."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from .conftest import ROOT, call, load_script

reach_where = load_script("reach_where")
RESULTS = ROOT / "experiments" / "results"


def test_a_run_of_another_task_or_no_run_is_refused(tmp_path):
    rc, out, err = call(reach_where.main, [str(RESULTS / "door" / "state"), "--out", str(tmp_path / "w.json")])
    assert rc == 2 and "is a door run; this measures tactile_reach runs" in err and err.count("\n") == 1
    rc, _, err = call(reach_where.main, [str(tmp_path / "absent")])
    assert rc == 2 and err.startswith("reach_where.py: error:")
    rc, _, err = call(reach_where.main, [str(RESULTS / "tactile_reach" / "state"), "--episodes", "0"])
    assert rc == 2 and "--episodes" in err
    assert not (tmp_path / "w.json").exists()


def test_the_summary_counts_presses_and_the_first_feature_pressed():
    # Two episodes, three steps, features (square, triangle, sphere); the target is the triangle.
    press = np.zeros((3, 2, 3), bool)
    press[1, 0, 0] = True          # episode 0 presses the square first ...
    press[2, 0, 1] = True          # ... then the target
    press[2, 1, 1] = True          # episode 1 goes to the target alone
    dist = np.full((3, 2, 3), 0.1)
    dist[2, :, 1] = 0.01
    steps = {"distance": dist, "press": press, "centre": np.full((3, 2), 0.03),
             "success": np.array([True, True]), "return": np.array([5.0, 7.0])}
    report = reach_where.summarise(steps, "triangle")
    assert report["features"]["square"]["episodes_pressed"] == 0.5
    assert report["features"]["triangle"]["episodes_pressed"] == 1.0 and report["features"]["sphere"]["episodes_pressed"] == 0
    assert report["episodes_pressing_another_feature_first"] == 0.5
    assert report["final_m"] == pytest.approx({"target": 0.01, "nearest_other": 0.1, "top_centre": 0.03})
    assert report["return_mean"] == 6.0 and report["success_rate"] == 1.0


@pytest.mark.slow
def test_the_state_teachers_episodes_match_evaluate(tmp_path):
    from vtjax import train
    from vtjax.runs.policy import load_agent

    run = RESULTS / "tactile_reach" / "state"
    rc, out, err = call(reach_where.main, [str(run), "--seed", "1", "--episodes", "3", "--out", str(tmp_path / "w.json")])
    assert rc == 0, err
    report = json.loads((tmp_path / "w.json").read_text())
    assert report == json.loads(out) and report["seed"] == 1 and report["episodes"] == 3
    loaded = load_agent(run, seed=1)
    env = loaded.trainer.eval_env
    oracle = jax.device_get(jax.jit(lambda a, k: train.evaluate(a, env, k, 3))(loaded.agent, jax.random.key(0)))
    assert report["success_rate"] == pytest.approx(float(np.mean(oracle["success"])))
    assert report["return_mean"] == pytest.approx(float(np.mean(oracle["return"])), rel=1e-5)
    # A success is a press of the target: every successful episode pressed it.
    assert report["features"]["triangle"]["episodes_pressed"] >= report["success_rate"]
