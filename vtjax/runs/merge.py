"""Seeds trained apart (other processes, other machines) gathered into one run folder.

    merge_runs(["gpu/door_s0", "gpu/door_s1", "gpu/door_s2"], "runs/door_vtp_mp")

Each source is a finished run folder of the same config (its seed aside) and the same
teacher, for students. The other run options (preset, videos, checkpoints kept, seed layout,
TensorBoard) are the first source's, unchecked: they change how a run was made, not what its
seed folders hold. The new folder has run.py's layout, as if the seeds had trained together:
each source's `seed_<n>/` copied whole, their `videos/`, a config.json whose "seeds" are the
union (the config's seed the first) and whose "merged_from" names each source with its
command, commit, host, versions and protocol episodes (kept at the top too where all agree),
and the run's eval.json computed as the loop computes it. Nothing is written unless every
check passes, and nothing is overwritten: the new folder must be absent or empty.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil
import tempfile

from vtjax.config import to_dict
from vtjax.runs.checkpoint import CheckpointError
from vtjax.runs.errors import RunError
from vtjax.runs.files import write_json
from vtjax.runs.folders import CONFIG_FILE, EVAL_FILE, VIDEO_DIR, run_summary, seed_dir
from vtjax.runs.record import check_new_folder, now, read_record

# Options whose difference would make the seeds' files mean different things.
SAME_OPTIONS = ("distill",)
# What "merged_from" keeps of each source's record. protocol_episodes too: a seed trained
# without its protocols (a GPU run that leaves them to evaluate.py) merges with one that has them.
SOURCE_FIELDS = ("command", "git", "host", "versions", "created", "resumed", "protocol_episodes")


def merge_runs(sources, out) -> dict:
    """The record (config.json) of the new run folder `out` holding every seed of `sources`.
    RunError, with nothing written, for fewer than two sources, a source that is not a
    readable run folder or has a seed without its final evaluation, configs or options that
    differ beyond the seed, a seed in two sources, a video in two sources, or an `out` that
    holds files; a failure to read or write a file is a RunError too."""
    sources = [pathlib.Path(s) for s in sources]
    out = pathlib.Path(out)
    if len(sources) < 2:
        raise RunError(f"merging needs at least two run folders, got {len(sources)}")
    records = []
    for src in sources:
        try:
            records.append(read_record(src))
        except CheckpointError as e:
            raise RunError(f"cannot merge {src}: {e}") from None
    first = records[0]
    base = to_dict(dataclasses.replace(first.config, seed=0))
    owner: dict[int, pathlib.Path] = {}
    finals: dict[int, dict] = {}
    for rec in records:
        other = to_dict(dataclasses.replace(rec.config, seed=0))
        changed = _differences(base, other) + [f"{k}: {first.data.get(k)!r} -> {rec.data.get(k)!r}"
                                               for k in SAME_OPTIONS if first.data.get(k) != rec.data.get(k)]
        if changed:
            raise RunError(f"cannot merge {rec.path} with {first.path}: they differ beyond the seed: {'; '.join(changed)}")
        for seed in rec.seeds:
            if seed in owner:
                raise RunError(f"cannot merge: seed {seed} is in both {owner[seed]} and {rec.path}")
            owner[seed] = rec.path
            finals[seed] = _final(rec, seed)
    videos = _videos(sources)
    check_new_folder(out)

    seeds = sorted(owner)
    record = {**first.data, "config": to_dict(dataclasses.replace(first.config, seed=seeds[0])), "seeds": seeds,
              "merged_from": [{"path": str(rec.path), "seeds": list(rec.seeds), **{k: rec.data[k] for k in SOURCE_FIELDS
                                                                                  if k in rec.data}}
                              for rec in records]}
    for key in SOURCE_FIELDS:  # each source's own, kept under merged_from
        agreed = key == "protocol_episodes" and len({json.dumps(rec.data.get(key)) for rec in records}) == 1
        if not agreed:
            record.pop(key, None)
    record["created"] = now()
    parent = out.absolute().parent
    made = [p for p in (parent, *parent.parents) if not p.exists()]  # folders to remove again on failure
    try:
        parent.mkdir(parents=True, exist_ok=True)
        # Built beside `out` in a folder of its own and renamed into place: a failure leaves no
        # half-merged folder, and nothing of the user's is touched.
        tmp = pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.merging-", dir=parent))
    except OSError as e:
        raise RunError(f"cannot merge into {out}: {e}") from None
    try:
        for seed in seeds:
            shutil.copytree(seed_dir(owner[seed], seed), seed_dir(tmp, seed))
        for name, path in videos.items():
            (tmp / VIDEO_DIR).mkdir(exist_ok=True)
            shutil.copy2(path, tmp / VIDEO_DIR / name)
        write_json(tmp / CONFIG_FILE, record)
        write_json(tmp / EVAL_FILE, run_summary({s: finals[s] for s in seeds}))
        if out.exists():
            out.rmdir()  # empty: check_new_folder said so
        os.replace(tmp, out)
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        for folder in made:  # innermost first
            try:
                folder.rmdir()
            except OSError:
                break
        if isinstance(e, OSError):
            raise RunError(f"cannot merge into {out}: {e}") from None
        raise
    return record


def _differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += _differences(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append(f"{prefix}{key}: {x!r} -> {y!r}")
    return out


def _final(rec, seed: int) -> dict:
    """A seed's final evaluation (its eval.json at the run's last step); RunError otherwise."""
    path = seed_dir(rec.path, seed) / EVAL_FILE
    try:
        final = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise RunError(f"cannot merge: seed {seed} of {rec.path} has no final evaluation ({path}: {e})") from None
    keys = ("step", "return_mean", "return_std", "success_rate", "contacts_mean")
    if not isinstance(final, dict) or any(k not in final for k in keys):
        raise RunError(f"cannot merge: {path} is not a final evaluation (it needs {', '.join(keys)})")
    if final["step"] < rec.config.steps:
        raise RunError(f"cannot merge: seed {seed} of {rec.path} has not finished: its final evaluation is at step "
                       f"{final['step']} of {rec.config.steps}")
    return final


def _videos(sources) -> dict[str, pathlib.Path]:
    found: dict[str, pathlib.Path] = {}
    for src in sources:
        folder = src / VIDEO_DIR
        try:
            paths = sorted(folder.iterdir()) if folder.is_dir() else []
        except OSError as e:
            raise RunError(f"cannot merge: {folder}: {e}") from None
        for path in paths:
            if path.name in found:
                raise RunError(f"cannot merge: {path.name} is in both {found[path.name].parent} and {folder}")
            found[path.name] = path
    return found


__all__ = ["SAME_OPTIONS", "SOURCE_FIELDS", "merge_runs"]
