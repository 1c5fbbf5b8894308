"""experiments/table1.py: Table I from finished runs beside the paper's numbers; --run; bad input."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from .conftest import EVAL_TINY, assert_usage_error, call, load_script, snapshot, ROOT

table1 = load_script("table1")


def _fmt(mean, std):
    return table1._fmt(mean, std)


def _rows(out):
    """The Markdown table's rows in table1's output, as lists of stripped cells (header first)."""
    return [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines() if line.startswith("| ")]


def _vtjax_row(rows, evaluation):
    """The vtjax row of an evaluation ("Training", "Same", "DR Visual", ...)."""
    return next(r for r in rows if r[1].startswith(evaluation) and r[2] == "vtjax")


def test_paper_numbers_are_the_papers_table():
    p = table1.PAPER
    assert p["tactile_reach", "training", "vtp_mp"] == (160, 79) and p["tactile_reach", "training", "vtp_tac_gate"] == (236, 126)
    assert p["door", "dr_visual", "tp_mp"] == (366, 2) and p["tactile_lift", "dr_dynamics", "vtp_mp_dr_dyn"] == (257, 103)
    assert ("tactile_reach", "dr_dynamics", "vtp_mp") not in p and ("tactile_lift", "training", "vtp_sp") not in p
    # SPEC section 5's training rows, column by column
    spec = {"tactile_reach": [107, 160, 109, 236, 109, 67, 115, 74], "door": [340, 369, 272, 277, 227, 245, 27, 210],
            "tactile_lift": [146, 167, None, 194, 167, 68, 40, 44]}
    cols = ["vp_mp", "vtp_mp", "vtp_sp", "vtp_tac_gate", "vtp_no_tac_aug", "vtp_cam_drop", "vtp_drtd3", "tp_mp"]
    for task, means in spec.items():
        assert [p.get((task, "training", c), (None,))[0] for c in cols] == means


def test_table_from_an_evaluated_run(evaluated_run, tmp_path):
    folder = evaluated_run[0]
    record = json.loads((folder / "evaluation.json").read_text())
    before = snapshot(folder)
    rc, out, err = call(table1.main, [folder.parent, "--out", tmp_path / "t1"])
    assert rc == 0, err
    assert snapshot(folder) == before
    md = (tmp_path / "t1.md").read_text()
    assert md == out.rstrip("\n") + "\n" or md.strip() in out
    lines = md.splitlines()
    header = next(line for line in lines if line.startswith("| task |"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    vtp = cols.index("VTP MP")
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines if line.startswith("| ") and line is not header]
    training = next(r for r in rows if r[0] == "TactileReach")
    assert training[1].startswith("Training") and training[2] == "vtjax"
    t = record["training"]
    assert training[vtp] == _fmt(t["return_mean"], t["return_std"])
    assert rows[rows.index(training) + 1][vtp] == "160 ± 79"  # the paper's line right below
    same = _vtjax_row(rows, "Same")
    assert same[vtp] == _fmt(record["protocols"]["same"]["return_mean"], record["protocols"]["same"]["return_std"])
    assert training[cols.index("VTP Tac Gate")] == "—"
    assert "Missing cells" in md and "VTP Tac Gate: no run" in md and "Door / VTP MP: no run" in md
    assert f"best seed {record['best_seed']}" in md and "2 seed(s) at step 40" in md
    # Door and TactileLift get the DR Dynamics rows the paper has; TactileReach one since the run has it
    assert any(r[0] == "Door" for r in rows) and sum(r[1] == "DR Dynamics" for r in rows) == 3

    with (tmp_path / "t1.csv").open(newline="") as f:
        table = list(csv.reader(f))
    assert table[0] == cols and [c.strip() for c in table[1]] == training
    with (tmp_path / "t1_long.csv").open(newline="") as f:
        long = {(r["task"], r["evaluation"], r["column"]): r for r in csv.DictReader(f)}
    cell = long["tactile_reach", "dr_visual", "vtp_mp"]
    assert float(cell["mean"]) == pytest.approx(record["protocols"]["dr_visual"]["return_mean"])
    assert float(cell["paper_mean"]) == 58 and cell["seeds"] == "1" and cell["run"] == str(folder)
    assert long["door", "training", "vtp_tac_gate"]["mean"] == "" and long["door", "training", "vtp_tac_gate"]["paper_mean"] == "277.0"


def test_results_layout_fills_the_training_row(tmp_path):
    rc, out, err = call(table1.main, [ROOT / "experiments" / "results", "--tasks", "tactile_reach",
                                      "--out", tmp_path / "t"])
    assert rc == 0, err
    row = next(line for line in out.splitlines() if line.startswith("| TactileReach"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # VTP MP: every seed folder's last evaluation, pooled (seeds 0 and 2 at 100k, seed 1 cut short at 90k)
    last = [x for folder in sorted((ROOT / "experiments/results/tactile_reach").glob("mp_drqv2_seed*")) +
            [ROOT / "experiments/results/tactile_reach/mp_drqv2"]
            for x in json.loads((folder / "eval.json").read_text())[-1]["return"]]
    assert len(last) == 15
    assert _fmt(float(np.mean(last)), float(np.std(last))) in cells
    assert "Training row from" in out


def test_results_layout_with_protocol_json_fills_the_protocol_rows(tmp_path):
    run = tmp_path / "results" / "mp_drqv2"
    shutil.copytree(ROOT / "experiments/results/tactile_reach/mp_drqv2", run)
    per = {"return": [100.0, 120.0], "success": [0.0, 1.0], "contacts": [3.0, 5.0]}
    (run / "protocol.json").write_text(json.dumps({
        "same": {"mean": 110.0, "std": 10.0, "success_rate": 0.5, "contacts_mean": 4.0, "episodes": 2, **per},
        "dr_visual": {"mean": 40.0, "std": 2.0, "success_rate": 0.0, "contacts_mean": 1.0, "episodes": 2, **per},
        "step": 100000, "seed": 0, "wall_s": 1.0}))
    rc, out, err = call(table1.main, [tmp_path / "results", "--tasks", "tactile_reach", "--out", tmp_path / "t"])
    assert rc == 0, err
    rows = _rows(out)
    vtp = rows[0].index("VTP MP")
    same = _vtjax_row(rows, "Same")
    vis = _vtjax_row(rows, "DR Visual")
    assert same[vtp] == "110 ± 10" and vis[vtp] == "40 ± 2"
    assert "Same/DR rows from protocol.json" in out
    assert not any(r[1] == "DR Dynamics" for r in rows)  # neither we nor the paper have it for TactileReach


def _seed_folder(src, dst, seed, last_return, same_mean):
    """A copy of a learning_curve.py folder as seed `seed`, with its last evaluation's returns
    and a protocol.json whose Same mean is `same_mean`."""
    shutil.copytree(src, dst)
    config = json.loads((dst / "config.json").read_text())
    (dst / "config.json").write_text(json.dumps({**config, "seed": seed}))
    evals = json.loads((dst / "eval.json").read_text())
    evals[-1]["return"] = last_return
    (dst / "eval.json").write_text(json.dumps(evals))
    per = {"return": [same_mean] * 2, "success": [0.0, 0.0], "contacts": [0.0, 0.0]}
    (dst / "protocol.json").write_text(json.dumps({
        "same": {"mean": same_mean, "std": 0.0, "success_rate": 0.0, "contacts_mean": 0.0, "episodes": 2, **per},
        "step": 100000, "seed": seed, "wall_s": 1.0}))


def test_results_folders_of_several_seeds_form_one_run(tmp_path):
    src = ROOT / "experiments/results/tactile_reach/mp_drqv2"
    root = tmp_path / "results"
    _seed_folder(src, root / "mp_drqv2", 0, [10.0, 30.0], 111.0)
    _seed_folder(src, root / "mp_drqv2_seed1", 1, [50.0, 70.0], 222.0)  # the better seed
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--out", tmp_path / "t"])
    assert rc == 0, err
    rows = _rows(out)
    col = rows[0].index("VTP MP")
    training = _vtjax_row(rows, "Training")
    same = _vtjax_row(rows, "Same")
    assert training[col] == _fmt(40.0, 22.360679774997898)  # all 4 episodes of both seeds
    assert same[col] == "222 ± 0"  # the best seed's protocol
    assert "2 seeds" in out and "best seed (1" in out
    long = list(csv.DictReader((tmp_path / "t_long.csv").open()))
    assert {r["seeds"] for r in long if r["evaluation"] == "training" and r["column"] == "vtp_mp"} == {"2"}

    # A folder without --protocol-episodes (no such key, no protocol.json) is the same
    # experiment: it joins the Training row, and the Same row comes from the best seed that has
    # a protocol.json, which the note says.
    old = root / "mp_drqv2_seed2"
    _seed_folder(src, old, 2, [90.0, 90.0], 0.0)
    (old / "protocol.json").unlink()
    config = json.loads((old / "config.json").read_text())
    config.pop("protocol_episodes", None)
    (old / "config.json").write_text(json.dumps(config))
    (root / "mp_drqv2" / "config.json").write_text(json.dumps(
        {**json.loads((root / "mp_drqv2" / "config.json").read_text()), "protocol_episodes": 10}))
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--out", tmp_path / "v"])
    assert rc == 0, err
    rows = _rows(out)
    training = _vtjax_row(rows, "Training")
    same = _vtjax_row(rows, "Same")
    every = [10.0, 30.0, 50.0, 70.0, 90.0, 90.0]
    assert training[col] == _fmt(float(np.mean(every)), float(np.std(every)))
    assert same[col] == "222 ± 0"
    assert "3 seeds" in out and "among the seeds with a protocol.json: 0, 1; 2 without one" in out
    assert "last evaluations at steps 100000 (seed 0), 100000 (seed 1), 100000 (seed 2)" in out
    # one seed with a protocol.json among several: its rows, and the note says no choice was made
    (root / "mp_drqv2" / "protocol.json").unlink()
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--out", tmp_path / "w"])
    assert rc == 0, err
    same = _vtjax_row(_rows(out), "Same")
    assert same[col] == "222 ± 0"
    assert "protocol.json of seed 1, the only seed with one (0, 2 without one, so no best-seed choice)" in out
    shutil.rmtree(old)

    # A repeated seed is not merged: the two folders stay separate runs and one is chosen.
    _seed_folder(src, root / "mp_drqv2_again", 1, [0.0, 0.0], 5.0)
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--out", tmp_path / "u"])
    assert rc == 0, err
    assert "2 seeds" not in out


def test_dry_run_prints_the_commands_and_runs_nothing(evaluated_run, tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    shutil.copytree(evaluated_run[0], root / "done")
    for name in ("evaluation.json", "evaluation.csv"):
        (root / "done" / name).unlink()
    before = snapshot(root)
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach,door", "--columns", "vtp_mp,vp_mp_dr_vis",
                                      "--run", "--dry-run", "--steps", "40", "--seeds", "2", "--", "--image-size", "16"])
    assert rc == 0, err
    commands = [line[2:] for line in err.splitlines() if line.startswith("$ ")]

    def run_cmd(task, sensors, dr, col):
        return (f"python experiments/run.py --task {task} --agent mp_drqv2 --sensors {sensors}{dr} --steps 40 "
                f"--seeds 2 --out {root / task / col} --image-size 16")

    def eval_cmd(folder):
        return f"python experiments/evaluate.py {folder} --protocol all --episodes 5 --best-episodes 10"

    assert commands == [
        run_cmd("tactile_reach", "camera,proprio", " --dr visual", "vp_mp_dr_vis"),
        eval_cmd(root / "tactile_reach" / "vp_mp_dr_vis"),
        eval_cmd(root / "done"),
        run_cmd("door", "camera,proprio", " --dr visual", "vp_mp_dr_vis"),
        eval_cmd(root / "door" / "vp_mp_dr_vis"),
        run_cmd("door", "camera,tactile,proprio", "", "vtp_mp"),
        eval_cmd(root / "door" / "vtp_mp"),
    ]
    assert snapshot(root) == before


def test_run_evaluates_a_finished_run_without_evaluation(evaluated_run, tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    shutil.copytree(evaluated_run[0], root / "r")
    for name in ("evaluation.json", "evaluation.csv"):
        (root / "r" / name).unlink()
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--run",
                                      "--episodes", "2", "--best-episodes", "2"])
    assert rc == 0, err
    record = json.loads((root / "r" / "evaluation.json").read_text())
    assert set(record["protocols"]) == {"same", "dr_dynamics", "dr_visual"}
    # The same numbers as the fixture's evaluation: same checkpoints, same keys.
    expected = json.loads((evaluated_run[0] / "evaluation.json").read_text())
    assert record["training"]["return_mean"] == pytest.approx(expected["training"]["return_mean"])
    assert _fmt(record["training"]["return_mean"], record["training"]["return_std"]) in out
    assert (root / "table1.md").is_file()


@pytest.mark.parametrize("argv, fragments", [
    (["--tasks", "kitchen"], ["unknown task ['kitchen']", "tactile_reach, door, tactile_lift"]),
    (["--columns", "vtp_mp,nope"], ["unknown column ['nope']", "vtp_tac_gate"]),
    (["--", "--num-envs", "2"], ["--num-envs", "need --run"]),
    (["--dry-run"], ["--dry-run", "--run"]),
    (["--steps", "0", "--run"], ["--steps", "positive"]),
])
def test_bad_input_is_refused_untouched(evaluated_run, argv, fragments):
    root = evaluated_run[0].parent
    assert_usage_error(table1.main, [root, *argv], "table1.py", *fragments, folder=root)


def test_missing_root_is_refused(tmp_path):
    assert_usage_error(table1.main, [tmp_path / "absent"], "table1.py", "no folder", str(tmp_path / "absent"))
    assert not (tmp_path / "absent").exists()
