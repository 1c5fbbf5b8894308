"""vtjax.runs.metrics: the metrics files after interrupted processes, and the TensorBoard rows."""

import csv
import json

from vtjax.runs.metrics import Metrics, summary_row, write_row


def _rows(folder):
    """(metrics.jsonl rows, metrics.csv rows) of a seed folder."""
    jsonl = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
    with (folder / "metrics.csv").open(newline="") as f:
        return jsonl, list(csv.DictReader(f))


def test_truncate_keeps_each_step_once_and_rebuilds_the_csv(tmp_path):
    m = Metrics(tmp_path)
    m.truncate(0)
    for step in (20, 40, 60):
        m.append({"step": step, "time": 0.0, "loss": step / 10, **dict.fromkeys(Metrics.EVAL)})
    # What kills leave behind: a duplicate, a line cut short, rows past the checkpoint, a CSV
    # that lost its tail, and a CSV header of another layout.
    with (tmp_path / "metrics.jsonl").open("a") as f:
        f.write(json.dumps({"step": 40, "loss": 99.0}) + "\n" + '{"step": 80, "lo')
    (tmp_path / "metrics.csv").write_text("bogus,header\n1,2\n")
    kept = Metrics(tmp_path).truncate(60)
    assert [r["step"] for r in kept] == [20, 40, 60] and kept[1]["loss"] == 4.0
    jsonl, csv_rows = _rows(tmp_path)
    assert jsonl == kept and [int(r["step"]) for r in csv_rows] == [20, 40, 60]
    assert list(csv_rows[0])[:2] == ["step", "time"] and float(csv_rows[2]["loss"]) == 6.0
    assert Metrics(tmp_path).truncate(0) == [] and not (tmp_path / "metrics.csv").exists()


class _Writer:
    """A TensorBoard writer's interface, recording its calls."""

    def __init__(self):
        self.scalars, self.flushes = [], 0

    def add_scalar(self, tag, value, step):
        self.scalars.append((tag, value, step))

    def flush(self):
        self.flushes += 1


def test_write_row_appends_and_sends_every_value_but_step_time_and_none(tmp_path):
    writer = _Writer()
    m = Metrics(tmp_path)
    write_row(m, writer, {"step": 20, "time": 5.0, "loss": 0.5, "eval_return_mean": None})
    write_row(m, None, {"step": 40, "time": 6.0, "loss": 0.25, "eval_return_mean": 1.0})
    assert writer.scalars == [("loss", 0.5, 20)] and writer.flushes == 1
    jsonl, csv_rows = _rows(tmp_path)
    assert [r["loss"] for r in jsonl] == [0.5, 0.25] and [r["eval_return_mean"] for r in csv_rows] == ["", "1.0"]


def test_summary_row_blanks_means_over_nothing():
    seed_frames = summary_row({"updates": 0.0, "critic_loss": 0.0, "train_episodes": 0.0,
                               "train_episode_return": 0.0, "train_reward_mean": 0.1})
    assert seed_frames == {"updates": 0, "critic_loss": None, "train_episodes": 0, "train_episode_return": None,
                           "train_reward_mean": 0.1}
    assert summary_row({"updates": 4.0, "critic_loss": float("nan")})["critic_loss"] is None  # JSON-safe
