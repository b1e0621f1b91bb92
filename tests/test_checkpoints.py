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
    with pytest.raises(jp.JaxpixError, match="cannot be read") as info:
        restore_checkpoint(tmp_path / "ck", state, META)
    assert "\n" not in str(info.value)
    # a different structure cannot be restored into either
    other = init_state(SynthConfig(size=16, width_mult=0.25), optax.adam(1e-3), jax.random.key(0))
    save_checkpoint(tmp_path / "ck2", 1, state, META)
    with pytest.raises(jp.JaxpixError):
        restore_checkpoint(tmp_path / "ck2", other)
