"""vtjax.runs.checkpoint: orbax round trips of TrainState-like pytrees, keep-last-K, bad folders, config.json."""

import dataclasses
import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from vtjax.runs import checkpoint as ckpt

# A failed restore leaves orbax coroutines that are collected later, in whichever test runs then.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@struct.dataclass
class Agent:
    params: dict
    config: str = struct.field(pytree_node=False, default="cfg")


@struct.dataclass
class State:
    agent: Agent
    buffer: dict
    key: jax.Array
    step: jax.Array


def make_state(seed: int = 0, step: int = 7) -> State:
    k = jax.random.key(seed)
    return State(
        agent=Agent(params={"w": jax.random.normal(k, (3, 4)), "b": jnp.zeros(4)}),
        buffer={"img": jnp.full((2, 5, 5, 1), seed, jnp.uint8), "first": jnp.array([True, False]),
                "keys": jax.random.split(jax.random.key(seed + 1), 3), "rbg": jax.random.key(seed, impl="rbg")},
        key=jax.random.fold_in(k, 1),
        step=jnp.int32(step),
    )


def assert_same(a, b):
    def same(x, y):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            assert x.dtype == y.dtype
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert x.dtype == y.dtype

    jax.tree.map(same, a, b)


def test_round_trip_restores_arrays_keys_and_static_fields(tmp_path):
    state = make_state()
    with ckpt.Checkpoints(tmp_path / "ck") as c:
        c.save(7, state, meta={"wall_s": 1.5})
        template = jax.eval_shape(lambda: dataclasses.replace(make_state(), agent=Agent(
            params=make_state().agent.params, config="from-template")))
        restored, meta = c.restore(template)
    assert_same(restored.replace(agent=restored.agent.replace(config="cfg")), state)
    assert restored.agent.config == "from-template"
    assert meta["step"] == 7 and meta["wall_s"] == 1.5
    # Restored typed keys draw the same numbers as the saved ones.
    np.testing.assert_array_equal(jax.random.uniform(restored.key, (3,)), jax.random.uniform(state.key, (3,)))
    assert restored.buffer["rbg"].dtype == state.buffer["rbg"].dtype
    np.testing.assert_array_equal(jax.random.bits(restored.buffer["rbg"]), jax.random.bits(state.buffer["rbg"]))


def test_restore_agent_reads_only_the_agent(tmp_path):
    state = make_state(seed=3)
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, state)
        agent, meta = c.restore_agent(jax.eval_shape(lambda: make_state().agent))
    assert_same(agent, state.agent)
    assert meta["step"] == 1


def test_plain_pytree_without_agent_round_trips(tmp_path):
    tree = {"k": jax.random.key(4), "x": jnp.arange(5)}
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(2, tree)
        restored, _ = c.restore(jax.eval_shape(lambda: tree))
    assert_same(restored, tree)


def test_keeps_the_newest_k_and_restores_the_newest(tmp_path):
    with ckpt.Checkpoints(tmp_path, keep=2) as c:
        for step in (10, 20, 30, 40):
            c.save(step, make_state(seed=step, step=step))
        assert c.steps() == [30, 40]
        restored, meta = c.restore(jax.eval_shape(make_state))
        older, _ = c.restore(jax.eval_shape(make_state), step=30)
    assert meta["step"] == 40 and int(restored.step) == 40
    assert int(older.step) == 30
    assert sorted(p.name for p in tmp_path.iterdir()) == ["30", "40"]


def test_reopened_folder_lists_its_steps_and_keeps_pruning(tmp_path):
    with ckpt.Checkpoints(tmp_path, keep=2) as c:
        c.save(1, make_state(step=1))
        c.save(2, make_state(step=2))
    with ckpt.Checkpoints(tmp_path, keep=2) as c:
        assert c.latest_step() == 2
        c.save(3, make_state(step=3))
        assert c.steps() == [2, 3]


def test_saving_an_existing_step_again_is_a_no_op(tmp_path):
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(5, make_state(seed=1))
        c.save(5, make_state(seed=2))
        restored, _ = c.restore(jax.eval_shape(make_state))
    assert_same(restored.buffer["img"], make_state(seed=1).buffer["img"])


def test_half_written_steps_are_never_restored(tmp_path):
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, make_state(step=1))
        # An orbax temporary folder (a save cut short) and a step folder without commit metadata.
        shutil.copytree(tmp_path / "1", tmp_path / "2.orbax-checkpoint-tmp-1234")
        (tmp_path / "3").mkdir()
        (tmp_path / "3" / "state").mkdir()
        assert c.steps() == [1]
        restored, meta = c.restore(jax.eval_shape(make_state))
    assert meta["step"] == 1 and int(restored.step) == 1


def _corrupt(step_dir: pathlib.Path) -> None:
    for f in (step_dir / "state").rglob("*"):
        if f.is_file() and f.name == "manifest.ocdbt":
            f.write_bytes(b"not a manifest")


def test_corrupted_checkpoint_raises_checkpoint_error_naming_the_folder(tmp_path):
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, make_state(step=1))
        c.save(2, make_state(step=2))
        _corrupt(tmp_path / "2")
        with pytest.raises(ckpt.CheckpointError, match="step 2") as err:
            c.restore(jax.eval_shape(make_state))
    assert str(tmp_path) in str(err.value)
    assert "fall back to step 1" in str(err.value)


def test_corrupted_metadata_raises_checkpoint_error(tmp_path):
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, make_state())
        for f in (tmp_path / "1" / "meta").iterdir():
            if f.is_file() and f.name == "metadata":
                f.write_text("{not json")
        with pytest.raises(ckpt.CheckpointError, match=str(tmp_path)):
            c.read_meta()


def test_missing_or_empty_folder_raises_checkpoint_error(tmp_path):
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint folder"):
        ckpt.Checkpoints(tmp_path / "absent", create=False)
    assert not (tmp_path / "absent").exists()
    with ckpt.Checkpoints(tmp_path / "empty") as c:
        with pytest.raises(ckpt.CheckpointError, match="no complete checkpoint"):
            c.restore(jax.eval_shape(make_state))
        c.save(1, make_state())
        with pytest.raises(ckpt.CheckpointError, match="no checkpoint of step 9"):
            c.restore(jax.eval_shape(make_state), step=9)


def test_template_of_another_shape_raises_checkpoint_error(tmp_path):
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, make_state())
        wrong = jax.eval_shape(lambda: make_state().replace(buffer={**make_state().buffer,
                                                                     "img": jnp.zeros((2, 6, 6, 1), jnp.uint8)}))
        with pytest.raises(ckpt.CheckpointError, match="unreadable"):
            c.restore(wrong)


def test_read_run_config_errors_name_the_folder(tmp_path):
    with pytest.raises(ckpt.CheckpointError, match="not a run folder"):
        ckpt.read_run_config(tmp_path)
    (tmp_path / "config.json").write_text("{oops")
    with pytest.raises(ckpt.CheckpointError, match="cannot read"):
        ckpt.read_run_config(tmp_path)


def test_empty_leaves_round_trip(tmp_path):
    # orbax cannot write zero-size arrays; mjx.Data has some (act of a model without activations).
    tree = {"act": jnp.zeros((2, 0), jnp.float32), "flags": jnp.zeros((0,), bool),
            "keys": jax.random.split(jax.random.key(0), 0), "x": jnp.ones(3)}
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, tree)
        restored, _ = c.restore(jax.eval_shape(lambda: tree))
    assert restored["act"].shape == (2, 0) and restored["flags"].dtype == jnp.bool_
    assert restored["keys"].shape == (0,) and restored["keys"].dtype == tree["keys"].dtype
    np.testing.assert_array_equal(restored["x"], tree["x"])
    # All committed alike, as a mix would lower train_chunk to another program than a fresh state.
    assert {x.committed for x in jax.tree.leaves(restored) if x.size} == {True}
    assert restored["act"].committed and restored["flags"].committed and restored["keys"].committed


# ---------------------------------------------------------------------- crash safety and integrity

def _data_files(step_dir: pathlib.Path) -> list[pathlib.Path]:
    return sorted(f for f in step_dir.rglob("*") if f.is_file() and f.parent.name == "d")


def test_a_changed_array_byte_is_caught_by_its_checksum(tmp_path, monkeypatch):
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, make_state(step=1))
        meta = c.read_meta()
    assert set(meta["checksums"]) == {"agent", "state"} and "buffer/img" in meta["checksums"]["state"]
    # Whatever orbax's own checks let through (here: restored bytes that differ from the saved
    # ones), the CRC-32 in the metadata catches.
    real = ckpt._checksums
    monkeypatch.setattr(ckpt, "_checksums",
                        lambda tree: {k: v ^ (k == "params/w") for k, v in real(tree).items()})
    with ckpt.Checkpoints(tmp_path) as c:
        with pytest.raises(ckpt.CheckpointError, match=r"checksum mismatch in leaf params/w"):
            c.restore(jax.eval_shape(make_state))


def test_flipped_bytes_on_disk_are_never_restored_silently(tmp_path):
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, make_state(step=1))
    for f in _data_files(tmp_path / "1"):
        data = bytearray(f.read_bytes())
        data[len(data) // 2] ^= 0xFF
        f.write_bytes(bytes(data))
    with ckpt.Checkpoints(tmp_path) as c:
        with pytest.raises(ckpt.CheckpointError, match="step 1"):
            c.restore(jax.eval_shape(make_state))


def test_only_a_writer_deletes_the_leftovers_of_a_save_cut_short(tmp_path):
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, make_state(step=1))
    shutil.copytree(tmp_path / "1", tmp_path / "2.orbax-checkpoint-tmp")
    with ckpt.Checkpoints(tmp_path, create=False) as c:  # a reader (a resume's checks) leaves it
        assert c.steps() == [1]
    assert (tmp_path / "2.orbax-checkpoint-tmp").exists()
    with ckpt.Checkpoints(tmp_path, cleanup_tmp=True) as c:
        c.save(2, make_state(step=2))  # the same step again, after the crash
        assert c.steps() == [1, 2]
        restored, _ = c.restore(jax.eval_shape(make_state))
    assert int(restored.step) == 2 and not (tmp_path / "2.orbax-checkpoint-tmp").exists()


def test_check_reads_metadata_only_and_catches_garbage(tmp_path):
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, make_state(step=1))
        c.save(2, make_state(step=2))
    (tmp_path / "2" / "state" / "_METADATA").write_bytes(b"\x00garbage")
    with ckpt.Checkpoints(tmp_path, create=False) as c:  # a fresh manager, as a resume has
        assert c.check(1)["step"] == 1
        with pytest.raises(ckpt.CheckpointError, match="step 2.*fall back to step 1"):
            c.check()


def test_read_arrays_needs_no_template(tmp_path):
    state = make_state(seed=2, step=3)
    with ckpt.Checkpoints(tmp_path) as c:
        c.save(3, state)
    with ckpt.Checkpoints(tmp_path, create=False) as c:
        arrays = c.read_arrays()
    assert arrays["meta"]["step"] == 3
    np.testing.assert_array_equal(arrays["agent"]["params"]["w"], np.asarray(state.agent.params["w"]))
    np.testing.assert_array_equal(arrays["state"]["buffer"]["keys"], jax.random.key_data(state.buffer["keys"]))
    assert arrays["state"]["step"] == 3


def test_read_run_config_refuses_json_nested_too_deeply(tmp_path):
    (tmp_path / "config.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ckpt.CheckpointError, match="RecursionError"):
        ckpt.read_run_config(tmp_path)


def _replay_state(slots: int, steps: int = 6):
    """A state whose buffer is a real replay ring of `slots` slots per env, after `steps` steps."""
    from vtjax.agents import replay

    spec = {"proprio": jax.ShapeDtypeStruct((2,), jnp.float32)}
    buffer = replay.add_first(replay.init(spec, 1, num_envs=2, capacity=2 * slots),
                              {"proprio": jnp.zeros((2, 2))})
    for t in range(steps):
        frame = {"proprio": jnp.full((2, 2), t + 1.0)}
        buffer = replay.add(buffer, frame, jnp.full((2, 1), t), jnp.ones(2), jnp.array([t == 2, False]), frame)
    return make_state().replace(buffer=buffer)


def test_a_replay_of_another_size_is_resized_when_its_slots_fit(tmp_path):
    # A resume that changed --steps sizes the replay anew (vtjax.train.replay_slots).
    from vtjax.agents import replay

    with ckpt.Checkpoints(tmp_path) as c:
        c.save(1, _replay_state(10))  # written: 8 and 7 slots
        for slots in (16, 9):
            got, _ = c.restore(jax.eval_shape(lambda: _replay_state(slots)))
            assert got.buffer.capacity_per_env == slots
            assert_same(got.buffer, replay.resize(_replay_state(10).buffer, slots))
            assert_same(got.agent, make_state().agent)
        with pytest.raises(ckpt.CheckpointError, match="8 of them written.*has 8, which cannot hold them"):
            c.restore(jax.eval_shape(lambda: _replay_state(8)))
