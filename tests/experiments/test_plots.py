"""experiments/plots.py: learning curves, tactile contacts and robustness bars as PNG, from
run.py folders (a tiny run and the committed results); bad input."""

from __future__ import annotations

import numpy as np
from PIL import Image

from .conftest import ROOT, assert_usage_error, call, load_script, snapshot

plots = load_script("plots")


def _png(path):
    with Image.open(path) as img:
        assert img.format == "PNG" and img.size[0] > 300 and img.size[1] > 200
        pixels = np.asarray(img.convert("L"))
    assert pixels.std() > 5  # something is drawn
    return pixels


def test_plots_of_an_evaluated_run(evaluated_run, tmp_path):
    folder = evaluated_run[0]
    before = snapshot(folder)
    rc, out, err = call(plots.main, [folder.parent, "--out", tmp_path / "fig"])
    assert rc == 0, err
    names = sorted(p.name for p in (tmp_path / "fig").iterdir())
    assert names == ["contacts_tactile_reach.png", "learning_curves_tactile_reach.png", "robustness_tactile_reach.png",
                     "success_curves_tactile_reach.png"]
    for name in names:
        _png(tmp_path / "fig" / name)
    assert sorted(out.split()) == sorted(str(tmp_path / "fig" / n) for n in names)
    assert snapshot(folder) == before


def test_curves_average_seeds_on_shared_steps(finished_run):
    (run,) = plots.find_runs(finished_run)
    curves = run.curves()
    assert len(curves) == 2 and all(c.eval_steps == [20.0, 40.0] for c in curves)
    x, mean, lo, hi = plots._aggregate([c.eval_steps for c in curves], [c.eval_return for c in curves], "minmax")
    stacked = np.array([c.eval_return for c in curves])
    assert list(x) == [20.0, 40.0] and np.allclose(mean, stacked.mean(0))
    assert np.allclose(lo, stacked.min(0)) and np.allclose(hi, stacked.max(0))
    _, mean, lo, hi = plots._aggregate([c.eval_steps for c in curves], [c.eval_return for c in curves], "std")
    assert np.allclose(hi - mean, stacked.std(0)) and np.allclose(mean - lo, stacked.std(0))
    # one seed: the band is that seed's spread over its evaluation episodes
    c = curves[0]
    _, mean, lo, hi = plots._aggregate([c.eval_steps], [c.eval_return], "minmax", [c.eval_return_std])
    assert np.allclose(hi - mean, c.eval_return_std) and np.allclose(mean, c.eval_return)
    assert all(c.train_steps and all(v >= 0 for v in c.train_contacts) for c in curves)
    # success rates per evaluation, read from the same rows as the returns
    assert all(len(c.eval_success) == 2 and all(0 <= v <= 1 for v in c.eval_success) for c in curves)


def test_plots_of_the_committed_results(tmp_path):
    results = ROOT / "experiments" / "results" / "tactile_reach"
    before = snapshot(results)
    rc, out, err = call(plots.main, [results, "--out", tmp_path])
    assert rc == 0, err
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["contacts_tactile_reach.png", "learning_curves_tactile_reach.png", "robustness_tactile_reach.png",
                     "success_curves_tactile_reach.png"]
    for p in tmp_path.iterdir():
        _png(p)
    assert snapshot(results) == before
    runs = plots.find_runs(results)
    name = lambda r: (r.column or r.variant) + (" distilled" if r.distilled else "")  # noqa: E731
    assert sorted(map(name, runs)) == ["state_drqv2", "tp_mp", "vp_mp", "vtp_mp", "vtp_mp distilled", "vtp_tac_gate"]
    # evaluations per seed: every 10k steps to 100k; the VTP seed-1 runs were cut short at 90k / 98k;
    # the state run evaluates at the first 8,000-step chunk end past each 10k, from 16k to 104k; the
    # students every 10k to 40k
    assert {name(r): [len(c.eval_steps) for c in r.curves()] for r in runs} == {
        "tp_mp": [11], "vp_mp": [11], "vtp_mp": [11, 10, 11], "vtp_tac_gate": [11, 10, 11], "state_drqv2": [10, 10, 10],
        "vtp_mp distilled": [4, 4, 4]}


def test_bad_input_is_refused_and_writes_nothing(evaluated_run, tmp_path):
    root = evaluated_run[0].parent
    out = tmp_path / "out"
    assert_usage_error(plots.main, [tmp_path / "absent", "--out", out], "plots.py", "no folder")
    (tmp_path / "empty").mkdir()
    assert_usage_error(plots.main, [tmp_path / "empty", "--out", out], "plots.py", "no run folder")
    assert_usage_error(plots.main, [root, "--band", "wide", "--out", out], "plots.py", "'wide'", "minmax, std",
                       folder=root)
    assert not out.exists()
