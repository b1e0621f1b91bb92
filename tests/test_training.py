"""The rendered training set and the training step."""

import dataclasses
import json

import jax
import numpy as np
import optax
import pytest

import jaxpix as jp
from jaxpix.dataset import DataConfig, make_dataset
from jaxpix.synthesizer import FlowNet, SynthConfig
from jaxpix.train.trainer import TrainState, init_state, l1_loss, make_train_step

SMALL = DataConfig(
    streets=("downtown", "dusk"),
    colours=("red", "blue"),
    sbars=(10.0, 20.0),
    s_first=6.0,
    s_last=12.0,
    s_step=2.0,
    size=16,
)


def test_dataset_follows_the_protocol():
    ds = make_dataset(SMALL)
    n_groups, n_spacings = 2 * 2 * 1, 4  # streets x colours x positions; 6, 8, 10, 12 m
    assert len(ds) == n_groups * 2 * n_spacings
    assert SMALL.n_tuples() == len(ds)  # what train() checks the batch against, unrendered
    more = dataclasses.replace(SMALL, n_random_positions=2)
    assert more.n_tuples() == 3 * len(ds)
    assert ds.observations.shape == (n_groups * n_spacings, 16, 16, 3)
    assert ds.references.shape == (n_groups * 2, 16, 16, 3)
    # every tuple's images are the renders they claim to be
    cam = jp.Camera(width=16, height=16)
    render = jax.jit(jp.render)
    for k in (0, 5, len(ds) - 1):
        g = int(ds.group[k])
        street = jp.get_street(SMALL.streets[g // 2])
        leader = jp.get_leader(SMALL.colours[g % 2])
        sbar, obs, ref = ds.batch(k)
        np.testing.assert_allclose(obs, render(cam, street, leader, ds.spacing[k], 0.0), atol=1e-5)
        np.testing.assert_allclose(ref, render(cam, street, leader, sbar, 0.0), atol=1e-5)
    # deterministic, and extra camera positions come from the seed
    a = DataConfig(n_random_positions=3, seed=4).all_positions()
    np.testing.assert_array_equal(a, DataConfig(n_random_positions=3, seed=4).all_positions())
    assert a.shape == (4,) and a[0] == 0.0


def test_bad_data_config():
    with pytest.raises(jp.JaxpixError, match="spacings"):
        DataConfig(s_first=10.0, s_last=5.0)
    with pytest.raises(jp.JaxpixError, match="sbars"):
        DataConfig(sbars=(0.0,))


def test_train_step_lowers_the_l1_loss():
    ds = make_dataset(SMALL)
    cfg = SynthConfig(size=16, width_mult=0.25)
    opt = optax.adam(1e-3)
    # from a random flow (the default zero head starts at the copy baseline, already close)
    x = jax.numpy.zeros((1, 16, 16, 3))
    params = FlowNet(cfg, zero_head=False).init(jax.random.key(0), x, jax.numpy.zeros((1,)))
    state = TrainState(params, opt.init(params), jax.numpy.asarray(0))
    step = make_train_step(cfg, opt)
    sbar, obs, ref = ds.batch(np.arange(len(ds)))
    first = float(l1_loss(cfg, state.params, sbar, obs, ref))
    for _ in range(30):
        state, loss = step(state, sbar, obs, ref)
    assert int(state.step) == 30 and np.isfinite(float(loss))
    assert float(l1_loss(cfg, state.params, sbar, obs, ref)) < 0.9 * first


@pytest.mark.slow
def test_training_resumes_from_its_checkpoint(tmp_path):
    from jaxpix.train.loop import train

    data = DataConfig(
        streets=("downtown",),
        colours=("red",),
        sbars=(10.0, 20.0),
        s_first=6.0,
        s_last=20.0,
        s_step=2.0,
        size=16,
    )
    kw = dict(config="tiny", batch=4, eval_every=2, checkpoint_every=2, data=data, progress=False)
    run = tmp_path / "run"
    first = train(run, steps=3, **kw)
    assert first == {**first, "step": 3, "resumed_from": 0}
    # "killed" after step 3, inside a 4-step epoch: a new run on the same directory continues
    # from there, skipping the epoch's batches already seen, to the same parameters as a run
    # that was never interrupted
    again = train(run, steps=6, **kw)
    assert again["resumed_from"] == 3 and again["step"] == 6
    whole = train(tmp_path / "whole", steps=6, **kw)
    assert whole["resumed_from"] == 0
    resumed, uninterrupted = jp.load_synthesizer(run), jp.load_synthesizer(tmp_path / "whole")
    for a, b in zip(jax.tree.leaves(resumed.params), jax.tree.leaves(uninterrupted.params),
                    strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # another schedule cannot continue this optimizer state: a clear error, nothing deleted
    with pytest.raises(jp.JaxpixError, match="schedule"):
        train(run, config="tiny", steps=8, batch=4, data=data, schedule="cosine",
              progress=False)  # fmt: skip
    # nor can another batch size, learning rate or data set: each step would get other
    # batches or another rate than the run it continues
    for change in ({"batch": 2}, {"lr": 1e-4}, {"data": dataclasses.replace(data, s_step=1.0)}):
        with pytest.raises(jp.JaxpixError, match="holds a run with settings"):
            train(run, steps=8, **{**kw, **change})
    steps = [json.loads(line)["step"] for line in (run / "log.jsonl").read_text().splitlines()]
    assert steps == [2, 3, 4, 6]
    # a checkpoint from before the settings were recorded resumes, and says so
    from jaxpix.checkpoints import save_checkpoint
    from jaxpix.train.loop import CONFIGS

    cfg = CONFIGS["tiny"]
    old = tmp_path / "old"
    state = init_state(cfg, optax.adam(1e-3), jax.random.key(0))
    save_checkpoint(old, 2, state, {"config": "tiny", **cfg.to_meta(), "schedule": "constant"})
    with pytest.warns(UserWarning, match="predates recording training"):
        assert train(old, steps=4, **kw)["resumed_from"] == 2
    with pytest.raises(jp.JaxpixError, match="holds a model with config"):
        from jaxpix.checkpoints import restore_checkpoint
        from jaxpix.train.loop import CONFIGS

        state = init_state(CONFIGS["tiny"], optax.adam(1e-3), jax.random.key(0))
        restore_checkpoint(run, state, {"config": "default"})
