"""Checkpoints: round trip, and one-line errors for missing, mismatched and corrupt ones."""

import jax
import numpy as np
import optax
import pytest

import jaxpix as jp
from jaxpix.checkpoints import latest_step, restore_checkpoint, save_checkpoint
from jaxpix.synthesizer import SynthConfig
from jaxpix.train.trainer import init_state

CFG = SynthConfig(size=8, width_mult=0.25)
META = {"size": 8, "width_mult": 0.25}


def _state():
    return init_state(CFG, optax.adam(1e-3), jax.random.key(0))


def test_round_trip_keeps_the_newest(tmp_path):
    state = _state()
    save_checkpoint(tmp_path / "ck", 1, state, META)
    bumped = jax.tree_util.tree_map(lambda x: x + 1, state)
    save_checkpoint(tmp_path / "ck", 2, bumped, META)
    assert latest_step(tmp_path / "ck") == 2
    restored, step, meta = restore_checkpoint(tmp_path / "ck", state, META)
    assert step == 2 and meta == META
    for a, b in zip(
        jax.tree_util.tree_leaves(restored), jax.tree_util.tree_leaves(bumped), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_missing_mismatched_and_corrupt(tmp_path):
    state = _state()
    with pytest.raises(jp.JaxpixError, match="no checkpoint") as info:
        restore_checkpoint(tmp_path / "nothing", state)
    assert "\n" not in str(info.value)
    save_checkpoint(tmp_path / "ck", 5, state, META)
    with pytest.raises(jp.JaxpixError, match="holds a model with config"):
        restore_checkpoint(tmp_path / "ck", state, {"size": 16, "width_mult": 0.25})
    # damage every array file of the saved state
    for f in (tmp_path / "ck" / "5" / "state").rglob("*"):
        if f.is_file() and f.stat().st_size > 0 and f.suffix not in (".json",):
            f.write_bytes(b"\x00garbage")
    with pytest.raises(jp.JaxpixError, match="is damaged") as info:
        restore_checkpoint(tmp_path / "ck", state, META)
    assert "\n" not in str(info.value)
    # sealed as it is now (a user adopting it), orbax itself cannot read it: still one line
    jp.seal_checkpoint(tmp_path / "ck")
    with pytest.raises(jp.JaxpixError, match="cannot be read") as info:
        restore_checkpoint(tmp_path / "ck", state, META)
    assert "\n" not in str(info.value)
    # a different structure cannot be restored into either
    other = init_state(SynthConfig(size=16, width_mult=0.25), optax.adam(1e-3), jax.random.key(0))
    save_checkpoint(tmp_path / "ck2", 1, state, META)
    with pytest.raises(jp.JaxpixError):
        restore_checkpoint(tmp_path / "ck2", other)


# --- integrity: checksums, the fault test, non-finite values, cut-short saves ------------------

FAULTS = ("flip", "truncate", "append", "delete")


def _damage(path, fault: str) -> None:
    data = path.read_bytes()
    if fault == "flip":
        b = bytearray(data or b"\x00")
        b[len(b) // 2] ^= 0x10
        path.write_bytes(bytes(b))
    elif fault == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif fault == "append":
        path.write_bytes(data + b"\x00")
    else:
        path.unlink()


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _kinds(tmp_path):
    """(name, pristine directory, load(dir) -> pytree, expected pytree) for each kind of
    checkpoint jaxpix writes and reads: training, exported synthesizer, tuned gain, shipped."""
    import shutil

    from jaxpix.gains import initial_gain, load_gain, save_gain
    from jaxpix.pretrained import export_synthesizer

    state = _state()
    train = tmp_path / "train"
    save_checkpoint(train, 3, state, META)
    export = tmp_path / "export"
    export_synthesizer(train, export)
    camera = jp.Camera(width=8, height=8)
    gain = initial_gain("pixelmap", camera)
    gain = type(gain)(gain.k + jax.numpy.arange(192.0).reshape(gain.k.shape))
    gdir = tmp_path / "gain"
    save_gain(gdir, gain, camera, step=2)
    shipped = tmp_path / "shipped"
    shutil.copytree(jp.DEFAULT_CHECKPOINT, shipped)
    return [
        ("training", train, lambda d: restore_checkpoint(d, state, META)[0], state),
        ("exported", export, lambda d: jp.load_synthesizer(d).params, state.params),
        ("gain", gdir, lambda d: load_gain(d, camera), gain),
        ("shipped", shipped, lambda d: jp.load_synthesizer(d).params,
         jp.load_synthesizer().params),
    ]  # fmt: skip


def test_every_damaged_file_is_refused_in_one_line_naming_it(tmp_path):
    """The fault test: flip a byte in, truncate, extend or delete each file of each kind of
    checkpoint; every case is refused with one line (or, for harmless damage to the checksum
    file itself, loads exactly)."""
    import shutil

    cases = refused = 0
    for name, pristine, load, expected in _kinds(tmp_path):
        for a, b in zip(_leaves(load(pristine)), _leaves(expected), strict=True):
            np.testing.assert_array_equal(a, b)
        files = sorted(p.relative_to(pristine) for p in pristine.rglob("*") if p.is_file())
        assert any(f.name == "jaxpix-checksums.json" for f in files), name
        for rel in files:
            for fault in FAULTS:
                case = tmp_path / "case"
                shutil.rmtree(case, ignore_errors=True)
                shutil.copytree(pristine, case)
                _damage(case / rel, fault)
                cases += 1
                try:
                    got = load(case)
                except jp.JaxpixError as e:
                    msg = str(e)
                    assert "\n" not in msg, (name, rel, fault, msg)
                    if rel.name != "jaxpix-checksums.json":
                        assert str(case / rel) in msg, (name, rel, fault, msg)
                    refused += 1
                    continue
                # loaded: only if it is exactly the saved state, and never for a data file
                assert rel.name == "jaxpix-checksums.json", (name, rel, fault)
                for a, b in zip(_leaves(got), _leaves(expected), strict=True):
                    np.testing.assert_array_equal(a, b)
    assert cases > 100 and refused >= cases - 4


def test_a_corrupt_checkpoint_is_one_line_on_the_cli_with_no_asyncio_noise(tmp_path):
    """Before checksums, orbax reached damaged files and its shutdown printed pages of
    'Event loop is closed' tracebacks after the error line."""
    import shutil
    import subprocess
    import sys

    ck = tmp_path / "ck"
    shutil.copytree(jp.DEFAULT_CHECKPOINT, ck)
    _damage(next(ck.rglob("manifest.ocdbt")), "flip")
    out = tmp_path / "v.png"
    res = subprocess.run(
        [sys.executable, "-m", "jaxpix.cli", "synth", "--checkpoint", str(ck), "-o", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "is damaged" in lines[0], res.stderr
    assert "Traceback" not in res.stderr and not out.exists()


def test_non_finite_values_are_never_saved_and_the_last_good_checkpoint_stays(tmp_path):
    state = _state()
    save_checkpoint(tmp_path / "ck", 1, state, META)
    poisoned = jax.tree_util.tree_map(lambda x: x * np.nan, state)
    with pytest.raises(jp.JaxpixError, match="not finite") as info:
        save_checkpoint(tmp_path / "ck", 2, poisoned, META)
    assert "\n" not in str(info.value)
    assert latest_step(tmp_path / "ck") == 1
    restored, step, _ = restore_checkpoint(tmp_path / "ck", state, META)
    assert step == 1
    for a, b in zip(_leaves(restored), _leaves(state), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_save_cut_short_is_refused_on_load_and_skipped_on_resume(tmp_path):
    from jaxpix.checkpoints import resume_step, seal_checkpoint, verify_checkpoint

    state = _state()
    bumped = jax.tree_util.tree_map(lambda x: x + 1, state)
    save_checkpoint(tmp_path / "ck", 1, state, META)
    save_checkpoint(tmp_path / "ck", 2, bumped, META)
    (tmp_path / "ck" / "2" / "jaxpix-checksums.json").unlink()  # killed before sealing
    with pytest.raises(jp.JaxpixError, match="no checksums"):
        restore_checkpoint(tmp_path / "ck", state, META)
    with pytest.warns(UserWarning, match="resuming from step 1"):
        assert resume_step(tmp_path / "ck") == 1
    restored, step, _ = restore_checkpoint(tmp_path / "ck", state, META, step=1)
    assert step == 1
    for a, b in zip(_leaves(restored), _leaves(state), strict=True):
        np.testing.assert_array_equal(a, b)
    # the resumed run reaches step 2 again and saves it over the cut-short one
    save_checkpoint(tmp_path / "ck", 2, bumped, META)
    assert verify_checkpoint(tmp_path / "ck") == 2
    restored, step, _ = restore_checkpoint(tmp_path / "ck", state, META)
    for a, b in zip(_leaves(restored), _leaves(bumped), strict=True):
        np.testing.assert_array_equal(a, b)
    (tmp_path / "ck" / "2" / "jaxpix-checksums.json").unlink()
    seal_checkpoint(tmp_path / "ck", 2)  # adopting a trusted checkpoint
    assert verify_checkpoint(tmp_path / "ck") == 2


def test_an_artifact_save_replaces_the_same_and_later_steps_and_nothing_else(tmp_path):
    """``replace=True`` (an export, the best gain): a rerun at the same step, or a best found
    at an earlier step after a resume, becomes the newest step; a plain save over a sealed
    step, and a replacing save over another kind of checkpoint, are refused."""
    from jaxpix.checkpoints import restore_raw

    meta = {"kind": "gain"}
    one = lambda v: {"g": np.full(3, v, np.float32)}  # noqa: E731
    save_checkpoint(tmp_path / "g", 10, one(1), meta, max_to_keep=2, replace=True)
    (tmp_path / "g" / ".notes.replaced").mkdir()  # a name a replacing save never makes
    save_checkpoint(tmp_path / "g", 10, one(2), meta, max_to_keep=2, replace=True)
    (tmp_path / "g" / ".notes.replaced").rmdir()  # left alone
    state, step, _ = restore_raw(tmp_path / "g")
    assert step == 10 and sorted(p.name for p in (tmp_path / "g").iterdir()) == ["10"]
    np.testing.assert_array_equal(state["g"], one(2)["g"])
    (tmp_path / "g" / ".10.replaced").mkdir()  # a replacing save killed mid-way left it
    save_checkpoint(tmp_path / "g", 8, one(3), meta, max_to_keep=2, replace=True)
    assert sorted(p.name for p in (tmp_path / "g").iterdir()) == ["8"]
    state, step, _ = restore_raw(tmp_path / "g")
    assert step == 8
    np.testing.assert_array_equal(state["g"], one(3)["g"])
    save_checkpoint(tmp_path / "g", 9, one(4), meta, max_to_keep=2, replace=True)
    assert latest_step(tmp_path / "g") == 9 and (tmp_path / "g" / "8").is_dir()  # older kept
    with pytest.raises(jp.JaxpixError, match="step 9 is already saved"):
        save_checkpoint(tmp_path / "g", 9, one(5), meta)
    # a save that fails (a full disk) leaves the artifact it was to replace in place
    import orbax.checkpoint as ocp

    def full(*a, **k):
        raise OSError("No space left on device")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ocp.CheckpointManager, "save", full)
        with pytest.raises(jp.JaxpixError, match="could not save step 9.*No space left"):
            save_checkpoint(tmp_path / "g", 9, one(6), meta, max_to_keep=2, replace=True)
    state, step, _ = restore_raw(tmp_path / "g")
    assert step == 9 and sorted(p.name for p in (tmp_path / "g").iterdir()) == ["8", "9"]
    np.testing.assert_array_equal(state["g"], one(4)["g"])
    # killed (Ctrl-C, SIGTERM) after orbax wrote the new step, before it was sealed: the old
    # one is back, and the unsealed new one gone
    import jaxpix.checkpoints as ck

    def killed(*a, **k):
        raise KeyboardInterrupt

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ck, "seal_checkpoint", killed)
        with pytest.raises(KeyboardInterrupt):
            save_checkpoint(tmp_path / "g", 9, one(7), meta, max_to_keep=2, replace=True)
    state, step, _ = restore_raw(tmp_path / "g")
    assert step == 9 and sorted(p.name for p in (tmp_path / "g").iterdir()) == ["8", "9"]
    np.testing.assert_array_equal(state["g"], one(4)["g"])
    save_checkpoint(tmp_path / "run", 9, _state(), META)
    for at in (9, 12):  # at its step or past it: never over another kind (a training run)
        with pytest.raises(jp.JaxpixError, match="another kind of checkpoint at step 9"):
            save_checkpoint(tmp_path / "run", at, one(5), meta, max_to_keep=1, replace=True)
    assert jp.verify_checkpoint(tmp_path / "run") == 9  # untouched


def test_a_first_save_cut_short_restarts_the_run_with_a_warning(tmp_path):
    from jaxpix.checkpoints import resume_step

    save_checkpoint(tmp_path / "ck", 4, _state(), META)
    (tmp_path / "ck" / "4" / "jaxpix-checksums.json").unlink()  # killed while sealing
    with pytest.warns(UserWarning, match="no step .* was sealed.*starting from step 0"):
        assert resume_step(tmp_path / "ck") is None
    save_checkpoint(tmp_path / "ck", 4, _state(), META)  # the restarted run's first save
    assert jp.verify_checkpoint(tmp_path / "ck") == 4
    # several steps and none sealed is no cut-short first save (a copy without checksums):
    # not restarted over, but refused on restore with the fix
    save_checkpoint(tmp_path / "ck", 6, _state(), META)
    for n in (4, 6):
        (tmp_path / "ck" / str(n) / "jaxpix-checksums.json").unlink()
    assert resume_step(tmp_path / "ck") == 6
    with pytest.raises(jp.JaxpixError, match="no checksums.*seal_checkpoint"):
        restore_checkpoint(tmp_path / "ck", _state(), META, step=6)


def test_a_training_stage_that_diverges_stops_and_keeps_its_last_good_checkpoint(tmp_path):
    """A stage whose parameters turn NaN (while its reported loss is still finite) stops with
    one line at its next checkpoint; the one before is kept and a resume starts from it."""
    import jax.numpy as jnp

    from jaxpix.train.finetune import run_stage
    from jaxpix.train.trainer import TrainState

    def step_fn(state, key):
        poison = jnp.where(state.step >= 3, jnp.nan, 1.0)
        params = jax.tree_util.tree_map(lambda p: p * poison, state.params)
        return TrainState(params, state.opt_state, state.step + 1), {"loss": jnp.float32(0.5)}

    state = _state()
    kw = dict(steps=6, seed=0, eval_every=2, checkpoint_every=2, desc="t", progress=False)
    with pytest.raises(jp.JaxpixError, match="not finite") as info:
        run_stage(tmp_path / "run", META, state, step_fn, lambda p: {}, **kw)
    assert "\n" not in str(info.value)
    assert latest_step(tmp_path / "run") == 2
    restored, step, _ = restore_checkpoint(tmp_path / "run", state, META)
    assert step == 2 and all(np.isfinite(a).all() for a in _leaves(restored))
