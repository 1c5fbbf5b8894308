"""Hostile input: hypothesis-generated command lines,
`vtjax.make` arguments, config files, corrupted checkpoints and run folders.

Every generated case is invalid by construction and must give one clear line
("run.py: error: ..."), exit status 2, no traceback, and no change to any existing file. The
command-line and config-file cases must be refused before `make_train` (nothing is built or
compiled: `make_train` raises if reached). Resume cases run over the stand-in trainer of
_reliability_support.py (orbax checkpoints of a few numbers), where a corruption may also
turn out harmless: then the resumed run must equal a resume of the intact folder.
"""

from __future__ import annotations

import collections
import importlib.util
import json
import pathlib
import shutil
import sys
import tempfile

import jax
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import vtjax
from vtjax import config as config_lib
from vtjax.config import COMPUTE_DTYPES, OBSERVATIONS, SENSORS, VARIANTS, AgentConfig, TrainConfig
from vtjax.runs import checkpoint as ckpt
from vtjax.runs import loop


def _load_support():
    name = "_reliability_support"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, pathlib.Path(__file__).with_name(f"{name}.py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


support = _load_support()
run = support.load_cli()
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

INT32_MAX = 2**31 - 1
FUZZ = settings(deadline=None, database=None, derandomize=True, print_blob=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.filter_too_much])
TRIED: collections.Counter = collections.Counter()  # hostile inputs tried, per test (printed at the end)
TRAIN_FIELDS = config_lib.field_types(TrainConfig)
AGENT_FIELDS = config_lib.field_types(AgentConfig)


class Reached(Exception):
    """make_train was called: validation let the input through."""


def _never_built(cfg):
    raise Reached(f"make_train reached with {cfg}")


def assert_refused(argv, capsys, *watched: pathlib.Path, where: str, builders: loop.Builders) -> str:
    """Exit 2, one 'run.py: error:' line and nothing else, no traceback, watched paths unchanged."""
    before = [support.snapshot(p) for p in watched]
    capsys.readouterr()
    rc = run.main(list(argv), builders=builders)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, (argv, err)
    assert len(lines) == 1 and lines[0].startswith("run.py: error: ") and len(lines[0]) > 25, (argv, err)
    assert "Traceback" not in err, err
    assert [support.snapshot(p) for p in watched] == before, argv
    TRIED[where] += 1
    return lines[0]


@pytest.fixture
def guarded():
    """Builders that fail the test if the run gets as far as building a trainer."""
    return loop.Builders(make_train=_never_built)


# ---------------------------------------------------------------------- value strategies

def _rejects(fn, text) -> bool:
    try:
        fn(text)
    except Exception:
        return True
    return False


junk_text = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=24)
non_integral = st.floats(allow_nan=False, allow_infinity=False).filter(lambda f: not float(f).is_integer())
not_an_int_text = st.one_of(
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1e999", "0x10", "ten", "1.5", "1,2", "1/2", "--", "∞", "٣.٥"]),
    non_integral.map(repr),
    junk_text.filter(lambda t: _rejects(lambda v: config_lib.coerce(v, int, "x"), t)))
non_positive = st.integers(max_value=0).map(str)
too_big = st.integers(min_value=INT32_MAX + 1, max_value=10**30).map(str)

CHOICE_FLAGS = {"--task": vtjax.TASKS, "--agent": tuple(VARIANTS), "--dr": ("none", "dynamics", "visual"),
                "--preset": tuple(run.PRESETS)}
CONFIG_INT_FLAGS = ("--steps", "--num-envs", "--eval-every", "--eval-episodes", "--image-size", "--horizon",
                    "--chunk-steps")
INT_FLAGS = CONFIG_INT_FLAGS + ("--checkpoint-every", "--keep-checkpoints")


def _not_a_choice(choices):
    return junk_text.filter(lambda t: t not in choices)


@st.composite
def bad_set_item(draw) -> str:
    """A --set KEY=VALUE that must be refused."""
    kind = draw(st.sampled_from(["unknown", "no_equals", "type", "range"]))
    if kind == "unknown":
        key = draw(st.from_regex(r"(agent\.)?[a-z][a-z_]{0,18}", fullmatch=True)
                   .filter(lambda k: k.removeprefix("agent.") not in AGENT_FIELDS
                           and (k.startswith("agent.") or k not in TRAIN_FIELDS) or k.endswith("variant")))
        return f"{key}={draw(junk_text)}"
    if kind == "no_equals":
        return draw(junk_text.filter(lambda t: "=" not in t or not t.partition("=")[0].strip()))
    if kind == "type":
        name, tp = draw(st.sampled_from([(k, t) for k, t in {**TRAIN_FIELDS, **AGENT_FIELDS}.items()
                                         if k not in ("agent", "variant")]))
        value = draw(bad_text_for(name, tp))
        return f"{name}={value}"
    name, value = draw(out_of_range())
    return f"{name}={value}"


def bad_text_for(name: str, tp):
    """Text that the field's type cannot parse (or, for strings, that no valid value equals)."""
    if tp is int:
        return not_an_int_text
    if tp is float:
        return st.one_of(st.sampled_from(["nan", "inf", "-inf", "", "1,5", "one"]),
                         junk_text.filter(lambda t: _rejects(float, t)))
    if tp is bool:
        return junk_text.filter(lambda t: _rejects(lambda v: config_lib.coerce(v, bool, "x"), t))
    if name == "stddev_schedule":
        return st.sampled_from(["1,2", "1,2,3,4", "a,b,c", "1,0.1,2.5", "[1, 0.1]", "[1, 0.1, \"x\"]", "",
                                "[", "1,nan,100", "-1,0.1,10", "1,0.1,0"])
    if name == "sensors":
        return junk_text.filter(lambda t: _rejects(run._sensors, t) and "camera" not in t)
    if name == "task":
        return _not_a_choice(vtjax.TASKS)
    if name == "fusion":
        return _not_a_choice(("multipath", "singlepath"))
    if name == "train_dr":
        return junk_text.filter(lambda t: t.lower() not in ("none", "null", "dynamics", "visual"))
    raise AssertionError(f"no bad text for {name}: {tp}")


@st.composite
def out_of_range(draw) -> tuple[str, object]:
    """(field, value) of the right type but outside its range."""
    name = draw(st.sampled_from([
        "lr", "discount", "critic_target_tau", "camera_dropout", "stddev_clip", "batch_size", "hidden_dim",
        "feature_dim", "update_every_steps", "replay_capacity", "frame_stack", "nstep", "num_seed_frames", "shift_pad",
        "num_train_steps", "horizon", "chunk_steps", "num_envs", "eval_every", "eval_episodes", "image_size", "seed"]))
    neg = st.floats(max_value=0.0, allow_nan=False, allow_infinity=False)
    big = st.integers(min_value=INT32_MAX + 1, max_value=10**20)
    value = draw({
        "lr": neg, "stddev_clip": st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False),
        "discount": st.one_of(neg, st.floats(min_value=1.0 + 1e-9, allow_nan=False, allow_infinity=False)),
        "critic_target_tau": st.one_of(neg, st.floats(min_value=1.0 + 1e-9, allow_nan=False, allow_infinity=False)),
        "camera_dropout": st.one_of(st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False),
                                    st.floats(min_value=1.0, allow_nan=False, allow_infinity=False)),
        "replay_capacity": st.one_of(st.integers(max_value=6), big),
        "num_seed_frames": st.one_of(st.integers(max_value=-1), big),
        "shift_pad": st.one_of(st.integers(max_value=-1), big),
        "image_size": st.one_of(st.integers(max_value=15), st.integers(min_value=1025, max_value=10**12)),
        "seed": st.one_of(st.integers(max_value=-1), big),
    }.get(name, st.one_of(st.integers(max_value=0), big)))
    return name, value


# ---------------------------------------------------------------------- the command line

@st.composite
def bad_item(draw) -> list[str]:
    kind = draw(st.sampled_from(["choice", "int", "sensors", "seeds", "set", "unknown_flag", "positional",
                                 "missing_value", "config", "out_in_file"]))
    if kind == "choice":
        flag = draw(st.sampled_from(sorted(CHOICE_FLAGS)))
        return [flag, draw(_not_a_choice(CHOICE_FLAGS[flag]))]
    if kind == "int":
        flag = draw(st.sampled_from(INT_FLAGS))
        values = [not_an_int_text, non_positive] + ([too_big] if flag in CONFIG_INT_FLAGS else [])
        return [flag, draw(st.one_of(*values))]
    if kind == "sensors":
        return ["--sensors", draw(junk_text.filter(lambda t: _rejects(run._sensors, t)))]
    if kind == "seeds":
        return ["--seeds", draw(st.one_of(
            st.sampled_from(["0,0", "-1", "0", "x", "1,,1", "", ",", "1,-2", "3,3,4"]),
            st.integers(min_value=10_001, max_value=10**9).map(str),
            st.integers(min_value=INT32_MAX + 1, max_value=10**20).map(lambda s: f"{s},"),
            junk_text.filter(lambda t: _rejects(run._seeds, t))))]
    if kind == "set":
        return ["--set", draw(bad_set_item())]
    if kind == "unknown_flag":
        return [draw(st.from_regex(r"--zz[a-z-]{0,10}", fullmatch=True))]
    if kind == "positional":
        return [draw(junk_text.filter(lambda t: t and not t.startswith("-")))]
    if kind == "missing_value":
        return [draw(st.sampled_from(["--task", "--steps", "--set", "--config", "--out", "--seeds", "--sensors"]))]
    if kind == "config":
        return ["--config", "/nonexistent/" + draw(st.from_regex(r"[a-z]{1,8}\.json", fullmatch=True))]
    return ["--out", "@FILE@/run"]  # a folder inside a file


VALID_PARTS = [["--task", "door"], ["--image-size", "16"], ["--horizon", "10"], ["--steps", "40"],
               ["--num-envs", "2"], ["--preset", "quick"], ["--agent", "drtd3"],
               ["--sensors", "camera,tactile,proprio"], ["--dr", "none"], ["--seeds", "2"],
               ["--set", "feature_dim=16"], ["--eval-every", "20"], ["--chunk-steps", "20"]]


@settings(FUZZ, max_examples=150)
@given(valid=st.lists(st.sampled_from(VALID_PARTS), max_size=5), bad=bad_item())
def test_fuzzed_command_lines_are_refused_before_anything_is_built(guarded, capsys, tmp_path, valid, bad):
    work = pathlib.Path(tempfile.mkdtemp(dir=tmp_path))
    afile = work / "afile"
    afile.write_text("x")
    out = work / "run"
    bad = [str(afile) if x == "@FILE@/run" else x for x in bad]
    bad = [str(afile / "run") if x == str(afile) and bad[0] == "--out" else x for x in bad]
    argv = ["--out", str(out), *[x for part in valid for x in part], *bad]  # the bad item last: nothing overrides it
    assert_refused(argv, capsys, work, builders=guarded, where="command line")
    assert not out.exists()


@settings(FUZZ, max_examples=20)
@given(names=st.lists(st.from_regex(r"[A-Za-z0-9_.-]{1,12}", fullmatch=True).filter(lambda n: n not in (".", "..")),
                      min_size=1, max_size=4, unique=True),
       content=st.binary(max_size=64))
def test_an_existing_run_folder_is_never_touched_without_resume(guarded, capsys, tmp_path, names, content):
    folder = pathlib.Path(tempfile.mkdtemp(dir=tmp_path))
    for name in names:
        (folder / name).write_bytes(content)
    line = assert_refused(["--out", str(folder), "--steps", "40"], capsys, folder,
                          builders=guarded, where="existing folder")
    assert "already exists" in line and "--resume" in line


# ---------------------------------------------------------------------- vtjax.make

VALID_MAKE = {"task": st.sampled_from(vtjax.TASKS),
              "sensors": st.sampled_from(["proprio", ("camera", "proprio"), "camera,tactile", ["tactile"]]),
              "dr": st.sampled_from([None, "dynamics", ("visual",), "dynamics,visual"]),
              "horizon": st.integers(1, 1000),
              "image_size": st.integers(config_lib.MIN_IMAGE_SIZE, config_lib.MAX_IMAGE_SIZE),
              "camera": st.sampled_from(["agentview", "frontview"])}
anything = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), junk_text,
                     st.lists(st.one_of(st.integers(), junk_text), max_size=3), st.dictionaries(junk_text, st.integers(),
                                                                                               max_size=2))
BAD_MAKE = {
    "task": anything.filter(lambda v: not (isinstance(v, str) and v in vtjax.TASKS)),
    "sensors": st.one_of(
        st.just(""), st.just(()), st.integers(), st.floats(), st.lists(st.integers(), min_size=1, max_size=3),
        st.sampled_from([("camera", "camera"), "proprio,proprio", ("sonar",), "camera,lidar", [None]]),
        junk_text.filter(lambda t: t.replace("+", ",").strip(",") != ""
                         and any(s not in SENSORS for s in t.replace("+", ",").split(",") if s))),
    "dr": st.one_of(st.sampled_from(["dynamic", "VISUAL", ("dynamics", "lighting"), [3], "none", "None"]),
                    st.integers(), junk_text.filter(lambda t: any(d not in ("dynamics", "visual")
                                                                  for d in t.replace("+", ",").split(",") if d))),
    "horizon": st.one_of(st.integers(max_value=0), st.floats(), st.booleans(), junk_text, st.none()),
    "image_size": st.one_of(st.integers(max_value=config_lib.MIN_IMAGE_SIZE - 1),
                            st.integers(min_value=config_lib.MAX_IMAGE_SIZE + 1), st.floats(), st.booleans(),
                            junk_text, st.none()),
    "camera": anything.filter(lambda v: not (isinstance(v, str) and v in ("agentview", "frontview"))),
}


@settings(FUZZ, max_examples=80)
@given(data=st.data(), bad_keys=st.sets(st.sampled_from(sorted(BAD_MAKE) + ["kwarg"]), min_size=1, max_size=3))
def test_fuzzed_make_arguments_raise_a_clear_error_without_building(data, bad_keys):
    kwargs = {k: data.draw(v, label=k) for k, v in VALID_MAKE.items()}
    for key in bad_keys - {"kwarg"}:
        kwargs[key] = data.draw(BAD_MAKE[key], label=f"bad {key}")
    if "kwarg" in bad_keys:
        name = data.draw(st.sampled_from(["target", "foo", "n_envs", "seed"]), label="kwarg")
        kwargs[name] = data.draw(anything.filter(lambda v: v not in ("square", "triangle", "sphere")
                                                 if isinstance(v, str) else True), label="kwarg value")
    with pytest.raises((ValueError, TypeError)) as err:
        vtjax.make(**kwargs)
    assert str(err.value).strip(), kwargs
    TRIED["vtjax.make"] += 1


# ---------------------------------------------------------------------- config files

def _bad_json_value(name: str, tp):
    """A JSON value of the wrong type for the field."""
    lists = st.lists(st.integers(), max_size=3)
    objects = st.dictionaries(st.text(max_size=5), st.integers(), max_size=2)
    if tp is int:
        return st.one_of(st.booleans(), st.none(), lists, objects, non_integral,
                         junk_text.filter(lambda t: _rejects(lambda v: config_lib.coerce(v, int, "x"), t)))
    if tp is float:
        return st.one_of(st.booleans(), st.none(), lists, objects, junk_text.filter(lambda t: _rejects(float, t)))
    if tp is bool:
        return st.one_of(st.integers(), st.none(), lists, objects,
                         junk_text.filter(lambda t: _rejects(lambda v: config_lib.coerce(v, bool, "x"), t)))
    if name == "stddev_schedule":
        return st.one_of(st.integers(), st.none(), objects, st.lists(st.floats(0, 1), max_size=2),
                         st.lists(st.floats(0, 1), min_size=4, max_size=5), st.just([1, 0.1, "x"]),
                         st.just([1, 0.1, 2.5]))
    if name == "sensors":
        return st.one_of(st.integers(), st.none(), objects, st.lists(st.integers(), min_size=1, max_size=2),
                         st.just(["camera", "sonar"]), st.just([]))
    if name in ("task", "fusion", "variant", "observation", "compute_dtype"):
        choices = {"task": vtjax.TASKS, "fusion": ("multipath", "singlepath"), "variant": tuple(VARIANTS),
                   "observation": OBSERVATIONS, "compute_dtype": COMPUTE_DTYPES}[name]
        return st.one_of(st.integers(), st.none(), lists, _not_a_choice(choices))
    if name == "train_dr":
        return st.one_of(st.integers(), lists, objects,
                         junk_text.filter(lambda t: t.lower() not in ("none", "null", "dynamics", "visual")))
    raise AssertionError(name)


@st.composite
def bad_config(draw) -> bytes:
    valid = {"task": "door", "horizon": 10, "image_size": 16, "agent": {"batch_size": 8, "hidden_dim": 32}}
    kind = draw(st.sampled_from(["unknown", "type", "agent_type", "range", "agent_not_object", "not_object",
                                 "truncated", "garbage", "deep", "run_config"]))
    if kind == "unknown":
        key = draw(st.text(min_size=1, max_size=12).filter(
            lambda k: k not in TRAIN_FIELDS and k not in AGENT_FIELDS and k not in ("steps", "config")))
        return json.dumps({**valid, key: draw(st.integers())}).encode()
    if kind in ("type", "agent_type"):
        fields = TRAIN_FIELDS if kind == "type" else AGENT_FIELDS
        name, tp = draw(st.sampled_from([(k, t) for k, t in fields.items() if k != "agent"]))
        value = draw(_bad_json_value(name, tp))
        data = {k: v for k, v in valid.items() if k != name}
        if kind == "agent_type":
            data["agent"] = {**{k: v for k, v in valid["agent"].items() if k != name}, name: value}
        else:
            data[name] = value
        return json.dumps(data).encode()
    if kind == "range":
        name, value = draw(out_of_range())
        data = {k: v for k, v in valid.items() if k != name}
        data["agent"] = {k: v for k, v in valid["agent"].items() if k != name}
        (data if name in TRAIN_FIELDS else data["agent"])[name] = value
        return json.dumps(data).encode()
    if kind == "agent_not_object":
        return json.dumps({**valid, "agent": draw(st.one_of(st.integers(), st.text(), st.lists(st.integers())))}).encode()
    if kind == "not_object":
        return json.dumps(draw(st.one_of(st.none(), st.integers(), st.text(), st.lists(st.integers())))).encode()
    if kind == "truncated":
        text = json.dumps(valid)
        return text[:draw(st.integers(0, len(text) - 1))].encode()
    if kind == "garbage":
        raw = draw(st.binary(min_size=1, max_size=200))
        try:
            assume(not isinstance(json.loads(raw), dict))
        except (ValueError, RecursionError):
            pass
        return raw
    if kind == "deep":
        depth = draw(st.integers(2_000, 200_000))
        return (("[" * depth) + ("]" * depth)).encode() if draw(st.booleans()) else \
            ('{"agent": ' * depth + "1" + "}" * depth).encode()
    # A run's config.json whose "config" carries a bad field.
    name, value = draw(out_of_range())
    cfg = {**valid, **({name: value} if name in TRAIN_FIELDS else {"agent": {**valid["agent"], name: value}})}
    return json.dumps({"config": cfg, "seeds": [0]}).encode()


@settings(FUZZ, max_examples=120)
@given(content=bad_config())
def test_fuzzed_config_files_are_refused_before_anything_is_built(guarded, capsys, tmp_path, content):
    work = pathlib.Path(tempfile.mkdtemp(dir=tmp_path))
    path = work / "c.json"
    path.write_bytes(content)
    assert_refused(["--config", str(path), "--out", str(work / "run")], capsys, work,
                   builders=guarded, where="config file")
    assert not (work / "run").exists()


# ---------------------------------------------------------------------- resume: run folders and checkpoints

BASE = [*support.FAST, "--steps", "60"]


@pytest.fixture(scope="module")
def fake_runs(tmp_path_factory):
    """Stand-in run folders: a tactile_reach run (checkpoints 20, 40, 60), a door run, and the
    tactile_reach run resumed intact to step 100 (what any harmless corruption must still give)."""
    root = tmp_path_factory.mktemp("fake_runs")
    for name, extra in (("reach", []), ("door", ["--task", "door"])):
        assert run.main([*BASE, *extra, "--out", str(root / name)], builders=support.FAKE) == 0
    shutil.copytree(root / "reach", root / "reach_resumed")
    assert run.main(["--resume", str(root / "reach_resumed"), "--steps", "100"], builders=support.FAKE) == 0
    return root


@pytest.fixture
def fake():
    return support.FAKE


def _copy(src: pathlib.Path, tmp_path: pathlib.Path) -> pathlib.Path:
    dst = pathlib.Path(tempfile.mkdtemp(dir=tmp_path)) / "run"
    shutil.copytree(src, dst)
    return dst


@st.composite
def corruption(draw, files: list[str], dirs: list[str]):
    op = draw(st.sampled_from(["truncate", "garbage", "flip", "delete", "delete_dir", "junk_step", "empty"]))
    if op == "delete_dir":
        return op, draw(st.sampled_from(dirs)), None
    if op == "junk_step":
        return op, draw(st.sampled_from(["80", "999", "61", "abc", "60.orbax-checkpoint-tmp"])), \
            draw(st.binary(max_size=40))
    target = draw(st.sampled_from(files))
    if op == "truncate":
        return op, target, draw(st.floats(0.0, 0.99))
    if op == "garbage":
        return op, target, draw(st.binary(max_size=300))
    if op == "flip":
        return op, target, (draw(st.integers(0, 10**6)), draw(st.integers(1, 255)))
    return op, target, None


def _apply(folder: pathlib.Path, op, target, arg) -> None:
    ck = folder / "seed_0" / "checkpoints"
    if op == "junk_step":
        (ck / target).mkdir(exist_ok=True)
        (ck / target / "_CHECKPOINT_METADATA").write_bytes(arg)
        return
    path = ck / target
    if not path.exists():  # removed by an earlier operation of the same example
        return
    if op == "delete_dir":
        shutil.rmtree(path)
    elif op == "delete":
        path.unlink()
    elif op == "empty":
        path.write_bytes(b"")
    elif op == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[:int(len(data) * arg)])
    elif op == "garbage":
        path.write_bytes(arg)
    elif op == "flip":
        data = bytearray(path.read_bytes())
        if data:
            pos, mask = arg
            data[pos % len(data)] ^= mask
            path.write_bytes(bytes(data))


def _tree(folder: pathlib.Path):
    ck = folder / "seed_0" / "checkpoints"
    files = sorted(str(p.relative_to(ck)) for p in ck.rglob("*") if p.is_file())
    dirs = sorted(str(p.relative_to(ck)) for p in ck.rglob("*") if p.is_dir())
    return files, dirs


OUTCOMES: collections.Counter = collections.Counter()


@pytest.fixture(scope="module")
def reach_tree(fake_runs):
    return _tree(fake_runs / "reach")


def test_corruptions_draw_from_every_checkpoint_file(reach_tree):
    files, dirs = reach_tree
    assert {"60/_CHECKPOINT_METADATA", "60/meta/metadata"} <= set(files) and "60/state" in dirs
    assert any("/d/" in f for f in files)  # array data


@settings(FUZZ, max_examples=70)
@given(data=st.data())
def test_fuzzed_checkpoint_corruption_is_refused_or_harmless(fake, fake_runs, reach_tree, capsys, tmp_path, data):
    files, dirs = reach_tree
    ops = data.draw(st.lists(corruption(files, dirs), min_size=1, max_size=3), label="operations")
    folder = _copy(fake_runs / "reach", tmp_path)
    for op in ops:
        _apply(folder, *op)
    before = support.snapshot(folder)
    capsys.readouterr()
    rc = run.main(["--resume", str(folder), "--steps", "100"], builders=fake)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    TRIED["checkpoint corruption"] += 1
    if rc == 2:
        lines = [x for x in err.splitlines() if x.strip()]
        assert len(lines) == 1 and lines[0].startswith("run.py: error: cannot resume"), err
        assert support.snapshot(folder) == before
        OUTCOMES["refused"] += 1
        return
    # Harmless (a file the restore does not need, an older step, a junk folder orbax ignores):
    # the resumed run is exactly the intact one's. (A resume from an older step recomputes the
    # rows after it; up to step 60 only the evaluation differs, which the original, 60-step run
    # did at its last step.)
    assert rc == 0, (ops, err)
    OUTCOMES["harmless"] += 1
    ref = fake_runs / "reach_resumed"

    def comparable(r):
        r = support.untimed(r)
        return r if r["step"] > 60 else {k: v for k, v in r.items() if not k.startswith("eval_")}

    assert [comparable(r) for r in support.rows(folder / "seed_0")[0]] == [comparable(r) for r in support.rows(ref / "seed_0")[0]], ops
    assert json.loads((folder / "seed_0" / "eval.json").read_text())["per_episode"] == \
           json.loads((ref / "seed_0" / "eval.json").read_text())["per_episode"]
    with ckpt.Checkpoints(folder / "seed_0" / "checkpoints", create=False) as c, \
            ckpt.Checkpoints(ref / "seed_0" / "checkpoints", create=False) as r:
        got, want = c.read_arrays(100), r.read_arrays(100)
    assert all(x.tobytes() == y.tobytes() for x, y in zip(jax.tree.leaves(got["state"]) + jax.tree.leaves(got["agent"]),
                                                         jax.tree.leaves(want["state"]) + jax.tree.leaves(want["agent"])))


def _bad_record_value(key: str):
    if key == "seeds":
        return st.one_of(st.integers(), st.text(max_size=5), st.just([]), st.just([0, 0]), st.just([-1]),
                         st.just([True]), st.just([0.5]), st.just([2**40]), st.dictionaries(st.text(max_size=3),
                                                                                             st.integers(), max_size=2))
    if key in ("checkpoint_every", "keep_checkpoints"):
        return st.one_of(st.integers(max_value=0), st.integers(min_value=INT32_MAX + 1), st.text(max_size=5),
                         st.booleans(), st.floats(), st.lists(st.integers(), max_size=2))
    if key == "resumed":
        return st.one_of(st.integers(), st.text(max_size=5), st.dictionaries(st.text(max_size=3), st.integers()))
    raise AssertionError(key)


@st.composite
def record_mutation(draw):
    kind = draw(st.sampled_from(["field", "config_type", "config_range", "config_unknown", "config_not_object",
                                 "agent_not_object", "not_object", "truncated", "garbage", "other_task",
                                 "other_seed"]))
    if kind == "field":
        key = draw(st.sampled_from(["seeds", "checkpoint_every", "keep_checkpoints", "resumed"]))
        return kind, key, draw(_bad_record_value(key))
    if kind == "config_type":
        name, tp = draw(st.sampled_from([(k, t) for k, t in {**TRAIN_FIELDS, **AGENT_FIELDS}.items() if k != "agent"]))
        return kind, name, draw(_bad_json_value(name, tp))
    if kind == "config_range":
        return (kind, *draw(out_of_range()))
    if kind == "config_unknown":
        return kind, draw(st.text(min_size=1, max_size=10).filter(lambda k: k not in TRAIN_FIELDS)), 1
    if kind in ("config_not_object", "agent_not_object", "not_object"):
        return kind, None, draw(st.one_of(st.integers(), st.text(max_size=5), st.lists(st.integers(), max_size=2)))
    if kind == "truncated":
        return kind, None, draw(st.floats(0.0, 0.99))
    if kind == "garbage":
        return kind, None, draw(st.binary(max_size=100))
    if kind == "other_task":
        return kind, "task", draw(st.sampled_from(["door", "tactile_lift"]))
    return kind, "seed", draw(st.integers(1, 1000))


def _mutate(path: pathlib.Path, kind, key, value) -> None:
    record = json.loads(path.read_text())
    text = None
    if kind == "field":
        record[key] = value
    elif kind in ("config_type", "config_range"):
        if key in TRAIN_FIELDS:
            record["config"][key] = value
        else:
            record["config"]["agent"][key] = value
    elif kind == "config_unknown":
        record["config"][key] = value
    elif kind == "config_not_object":
        record["config"] = value
    elif kind == "agent_not_object":
        record["config"]["agent"] = value
    elif kind == "not_object":
        record = value
    elif kind == "truncated":
        full = json.dumps(record)
        text = full[:int(len(full) * value)]
    elif kind == "garbage":
        path.write_bytes(value)
        return
    elif kind in ("other_task", "other_seed"):
        record["config"][key] = value
    path.write_text(text if text is not None else json.dumps(record))


@settings(FUZZ, max_examples=70)
@given(mutation=record_mutation())
def test_fuzzed_run_folder_configs_are_refused_untouched(fake, fake_runs, capsys, tmp_path, mutation):
    kind, key, value = mutation
    if kind == "config_type" and key == "num_train_steps":
        assume(_rejects(lambda v: config_lib.coerce(v, int, "x"), value))
    folder = _copy(fake_runs / "reach", tmp_path)
    _mutate(folder / "config.json", *mutation)
    line = assert_refused(["--resume", str(folder), "--steps", "100"], capsys, folder,
                          builders=fake, where="run folder config")
    if kind == "other_task":
        assert "does not match this run's state" in line
    if kind == "other_seed":
        assert "inconsistent: its config's seed is" in line


# ---------------------------------------------------------------------- a run folder of another task

def test_resume_of_another_tasks_folder_with_this_task_is_refused(fake, fake_runs, capsys, tmp_path):
    folder = _copy(fake_runs / "door", tmp_path)
    line = assert_refused(["--resume", str(folder), "--task", "tactile_reach"], capsys, folder,
                          builders=fake, where="other task")
    assert "only agent.num_train_steps (the steps) may change" in line and "task: 'door' -> 'tactile_reach'" in line


def test_checkpoints_of_another_task_under_this_runs_config_are_refused(fake, fake_runs, capsys, tmp_path):
    folder = _copy(fake_runs / "reach", tmp_path)
    shutil.rmtree(folder / "seed_0" / "checkpoints")
    shutil.copytree(fake_runs / "door" / "seed_0" / "checkpoints", folder / "seed_0" / "checkpoints")
    line = assert_refused(["--resume", str(folder), "--steps", "100"], capsys, folder,
                          builders=fake, where="other task")
    assert "unreadable (corrupted or does not match this run's state)" in line and "fall back to step 40" in line


def test_config_of_another_run_into_an_existing_folder_is_refused(guarded, fake_runs, capsys, tmp_path):
    folder = _copy(fake_runs / "reach", tmp_path)
    line = assert_refused(["--config", str(fake_runs / "door" / "config.json"), "--out", str(folder)], capsys,
                          folder, fake_runs / "door", builders=guarded, where="other task")
    assert "already exists" in line


@pytest.mark.parametrize("setup, fragment", [
    ("no_checkpoints", "nothing to resume"),
    ("empty_checkpoints", "no complete checkpoint"),
    ("only_tmp", "no complete checkpoint"),
    ("no_config", "not a run folder"),
])
def test_resume_of_a_folder_without_a_usable_checkpoint_is_refused(fake, fake_runs, capsys, tmp_path, setup, fragment):
    folder = _copy(fake_runs / "reach", tmp_path)
    ck = folder / "seed_0" / "checkpoints"
    if setup == "no_checkpoints":
        shutil.rmtree(ck)
    elif setup == "empty_checkpoints":
        shutil.rmtree(ck)
        ck.mkdir()
    elif setup == "only_tmp":
        for step in ("20", "40"):
            shutil.rmtree(ck / step)
        (ck / "60").rename(ck / "60.orbax-checkpoint-tmp")
    else:
        (folder / "config.json").unlink()
    assert fragment in assert_refused(["--resume", str(folder)], capsys, folder, builders=fake, where="no checkpoint")


def test_report_how_many_hostile_inputs_were_tried():
    """Last in the file: the count of hostile inputs (for the issue's closing note)."""
    total = sum(TRIED.values())
    print(f"\nhostile inputs tried: {total} {dict(TRIED)}; checkpoint corruptions: {dict(OUTCOMES)}")
    if TRIED:
        assert total >= 100
