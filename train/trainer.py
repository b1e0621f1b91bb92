"""The synthesizer's training step: L1 between the warped observation and the true reference
(the paper's loss), Adam at 1e-3 (its optimiser), one jitted update per batch.

The loop with evaluation, progress, checkpoints and resume is ``train.loop``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxpix.synthesizer import SynthConfig, Synthesizer


class TrainState(NamedTuple):
    params: dict
    opt_state: optax.OptState
    step: jnp.ndarray


def synthesize(config: SynthConfig, params, image, sbar):
    """ŷ̄ = I_Syn(s̄, y) for a batch: images (N, S, S, 3) in [0, 1], sbar (N,) metres."""
    return Synthesizer(config, params).batch(image, sbar)


def l1_loss(config: SynthConfig, params, sbar, observation, reference):
    return jnp.mean(jnp.abs(synthesize(config, params, observation, sbar) - reference))


def fresh_arrays(tree):
    """Copies of a pytree's arrays on the default device with its default sharding: arrays
    restored by orbax carry their own sharding, and a jitted step first called with them
    compiles a second time when it meets its own outputs."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)), tree)


def init_state(config: SynthConfig, optimizer: optax.GradientTransformation, key) -> TrainState:
    params = Synthesizer.init(config, key).params
    return TrainState(params, optimizer.init(params), jnp.asarray(0))


def make_train_step(config: SynthConfig, optimizer: optax.GradientTransformation):
    """``step(state, sbar, observation, reference) -> (state, loss)``, jitted, the state's
    buffers donated."""

    def step(state: TrainState, sbar, observation, reference):
        loss, grads = jax.value_and_grad(
            lambda p: l1_loss(config, p, sbar, observation, reference)
        )(state.params)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(params, opt_state, state.step + 1), loss

    return jax.jit(step, donate_argnums=0)
