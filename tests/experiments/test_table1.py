"""experiments/table1.py: Table I from finished runs beside the paper's numbers; --run; bad input."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from .conftest import assert_usage_error, call, load_script, snapshot, ROOT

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


def test_the_committed_results_give_the_committed_table(tmp_path, monkeypatch):
    """experiments/results/ (run folders) reproduce table1.md / .csv / _long.csv byte for byte
    with the README's command, and the VTP MP Training cell is every seed's final episodes pooled."""
    monkeypatch.chdir(ROOT)
    rc, out, err = call(table1.main, ["experiments/results", "--columns", "vp_mp,vtp_mp,vtp_tac_gate,tp_mp",
                                      "--out", tmp_path / "table1"])
    assert rc == 0, err
    for name in ("table1.md", "table1.csv", "table1_long.csv"):
        assert (tmp_path / name).read_text() == (ROOT / "experiments/results" / name).read_text(), name
    run = ROOT / "experiments/results/tactile_reach/vtp_mp"
    last = [x for seed in (0, 1, 2)
            for x in json.loads((run / f"seed_{seed}" / "eval.json").read_text())["per_episode"]["return"]]
    assert len(last) == 15
    assert _fmt(float(np.mean(last)), float(np.std(last))) in _vtjax_row(_rows(out), "Training")


def _run_folder(dst, seeds: dict):
    """A copy of the committed VTP MP run's config with `seeds` {seed: (last returns, Same mean
    or None for no protocol.json)}: each seed's eval.json, and its protocol.json if any."""
    dst.mkdir(parents=True)
    config = json.loads((ROOT / "experiments/results/tactile_reach/vtp_mp/config.json").read_text())
    (dst / "config.json").write_text(json.dumps({**config, "seeds": sorted(seeds)}))
    for seed, (returns, same_mean) in seeds.items():
        d = dst / f"seed_{seed}"
        d.mkdir()
        zeros = [0.0] * len(returns)
        (d / "eval.json").write_text(json.dumps({"step": 100000, "seed": seed, "per_episode": {
            "return": returns, "success": zeros, "contacts": zeros}}))
        if same_mean is not None:
            per = {"return": [same_mean] * 2, "success": [0.0, 1.0], "contacts": [3.0, 5.0]}
            (d / "protocol.json").write_text(json.dumps({
                "same": {"episodes": 2, "return_mean": same_mean, "return_std": 0.0, "success_rate": 0.5,
                         "contacts_mean": 4.0, "per_episode": per},
                "dr_visual": {"episodes": 2, "return_mean": 40.0, "return_std": 2.0, "success_rate": 0.0,
                              "contacts_mean": 1.0, "per_episode": per},
                "step": 100000, "seed": seed, "wall_s": 1.0}))


def test_protocol_rows_come_from_the_best_seed_with_a_protocol(tmp_path):
    root = tmp_path / "runs"
    _run_folder(root / "vtp_mp", {0: ([10.0, 30.0], 111.0), 1: ([50.0, 70.0], 222.0)})  # seed 1 is better
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--out", tmp_path / "t"])
    assert rc == 0, err
    rows = _rows(out)
    col = rows[0].index("VTP MP")
    assert _vtjax_row(rows, "Training")[col] == _fmt(40.0, 22.360679774997898)  # all 4 episodes of both seeds
    assert _vtjax_row(rows, "Same")[col] == "222 ± 0" and _vtjax_row(rows, "DR Visual")[col] == "40 ± 2"
    assert "2 seeds" in out and "best seed (1, highest last evaluation)" in out
    assert not any(r[1] == "DR Dynamics" for r in rows)  # neither we nor the paper have it for TactileReach
    long = list(csv.DictReader((tmp_path / "t_long.csv").open()))
    assert {r["seeds"] for r in long if r["evaluation"] == "training" and r["column"] == "vtp_mp"} == {"2"}

    # A seed without protocol.json joins the Training row; the Same row comes from the best seed
    # that has one, and the note says so.
    shutil.rmtree(root / "vtp_mp")
    _run_folder(root / "vtp_mp", {0: ([10.0, 30.0], 111.0), 1: ([50.0, 70.0], 222.0), 2: ([90.0, 90.0], None)})
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--out", tmp_path / "v"])
    assert rc == 0, err
    rows = _rows(out)
    every = [10.0, 30.0, 50.0, 70.0, 90.0, 90.0]
    assert _vtjax_row(rows, "Training")[col] == _fmt(float(np.mean(every)), float(np.std(every)))
    assert _vtjax_row(rows, "Same")[col] == "222 ± 0"
    assert "3 seeds" in out and "among the seeds with a protocol.json: 0, 1; 2 without one" in out
    assert "last evaluations at steps 100000 (seed 0), 100000 (seed 1), 100000 (seed 2)" in out
    # one seed with a protocol.json among several: its rows, and the note says no choice was made
    (root / "vtp_mp" / "seed_0" / "protocol.json").unlink()
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--out", tmp_path / "w"])
    assert rc == 0, err
    assert _vtjax_row(_rows(out), "Same")[col] == "222 ± 0"
    assert "protocol.json of seed 1, the only seed with one (0, 2 without one, so no best-seed choice)" in out

    # Two runs for one cell: the one with more seeds is used, and the note names the other.
    _run_folder(root / "vtp_mp_again", {1: ([0.0, 0.0], 5.0)})
    rc, out, err = call(table1.main, [root, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--out", tmp_path / "u"])
    assert rc == 0, err
    assert _vtjax_row(_rows(out), "Same")[col] == "222 ± 0"
    assert f"also found {root / 'vtp_mp_again'}" in out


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
