"""Tuning the pixel gain by gradient through renderer, synthesizer and ODE (issue 6).

``Episodes`` is a batch of closed-loop problems (street, leader, s̄, initial state), vmapped
as one program. ``closed_loop_cost`` is the mean over the batch of

    J = mean_t [ (x2/1 m)^2 + lam (x3/1 m/s)^2 + rho (u / force_max)^2 ]
        + collision_weight * mean_t relu(s_safe - s)^2          (metres^2)

which is differentiable (a collision freezes the state at s_min, so the penalty keeps
counting). ``tune`` runs optax Adam on the gain's parameters in scaled coordinates (each leaf
divided by its natural size, so one learning rate fits a gain of 983 and a mode weight of
0.1), evaluates a validation batch, stops early, and keeps the best gain; a non-finite
gradient is diagnosed term by term; a diverging cost stops the run with the last good gain.

The gradient is taken in reverse mode (one backward sweep that recomputes every frame) or in
forward mode (one tangent pass per parameter, carried along the forward simulation): forward
mode by default for a gain of at most ``FORWARD_MAX_PARAMS`` parameters (the scalar and the
PD gains), where it is the cheaper (docs/speed.md).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import numbers
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.flatten_util import ravel_pytree
from tqdm.auto import tqdm

from jaxpix.camera import Camera
from jaxpix.closedloop import Mode, SimConfig, check_inputs, simulate
from jaxpix.control import PAPER_GAIN, ErrorKind
from jaxpix.dynamics import CarFollowing, InitialState
from jaxpix.errors import (
    JaxpixError,
    as_enum,
    check_finite,
    check_range,
    check_type,
    concrete,
    real,
)
from jaxpix.files import check_output_dir
from jaxpix.gains import gain_name
from jaxpix.layers import Autodiff
from jaxpix.reference import OracleReference, check_reference_type
from jaxpix.scene import Scene, get_leader, get_street, stack
from jaxpix.stability import summarize

TERMS = ("tracking", "speed", "effort", "collision")
# Up to this many parameters a gain's gradient is taken in forward mode by default: one
# tangent per parameter rides along the forward pass, against a backward sweep that
# recomputes every frame (`jaxpix bench`: the gradient rows, docs/speed.md).
FORWARD_MAX_PARAMS = 2
# Forward mode asked for by name is refused above this many parameters: its tangents are
# vmapped, so a 64 x 64 pixel map would carry 4096 copies of the loop's state and images.
FORWARD_LIMIT = 64


@dataclasses.dataclass(frozen=True)
class CostConfig:
    """Weights of the cost (static). ``lam``: per (m/s)^2 of x3; ``rho``: per unit
    (u / force_max)^2; ``collision_weight`` on relu(s_safe - s)^2, s_safe in metres."""

    lam: float = 0.5
    rho: float = 1.0
    collision_weight: float = 100.0
    s_safe: float = 3.0
    kind: ErrorKind = ErrorKind.GENERALIZED

    def __post_init__(self):
        object.__setattr__(self, "kind", as_enum(ErrorKind, self.kind, "error image"))
        for name in ("lam", "rho", "collision_weight", "s_safe"):  # a weight < 0 rewards cost
            check_range(f"cost {name}", getattr(self, name), 0.0, fix="give a number >= 0")


@struct.dataclass
class Episodes:
    """A batch of closed-loop problems, each leaf with a leading batch axis."""

    street: object
    leader: object
    sbar: jnp.ndarray
    init: InitialState  # physical, leaves (N,)
    vbar: jnp.ndarray  # the cruise speed of the plant the episodes were drawn for, m/s

    def __len__(self):
        return int(self.sbar.shape[0])


def make_episodes(streets, colours, sbars, n: int, key, *, x2_range=(-6.0, 4.0),
                  x3_range=(-3.0, 3.0), dyn: CarFollowing) -> Episodes:  # fmt: skip
    """``n`` problems: street, colour and s̄ drawn uniformly from the given names and values,
    initial x2 (m) and x3 (m/s) uniform in their ranges, x1 = 0, at a random camera position
    in [0, 300) m (explicit PRNG ``key``). The errors are taken against each episode's s̄ and
    the v̄ of ``dyn`` (the plant the episodes will run on; ``tune`` and ``evaluate`` refuse
    another) and stored as physical initial states."""
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise JaxpixError(f"need a whole number of episodes, at least one, got {n!r}")
    for what, names in (("streets", streets), ("colours", colours), ("sbars", sbars)):
        if isinstance(names, str) or not isinstance(names, Sequence | np.ndarray) or not len(names):
            raise JaxpixError(f"{what} must be a non-empty list, got {names!r}")
    check_range("sbars", sbars, 0.0, lo_open=True, fix="give metres > 0")
    for what, rng in (("x2_range", x2_range), ("x3_range", x3_range)):
        check_finite(what, rng, "give two finite numbers, low and high")
        if np.shape(rng) != (2,) or not rng[0] <= rng[1]:
            raise JaxpixError(f"{what} must be (low, high) with low <= high, got {rng!r}")
    if min(float(v) for v in sbars) - x2_range[1] <= 1.5:
        raise JaxpixError(
            f"the closest start s̄ - x2 = {min(float(v) for v in sbars) - x2_range[1]:g} m is "
            "within 1.5 m; lower x2_range's high end"
        )
    try:
        k1, k2, k3, k4, k5, k6 = jax.random.split(key, 6)
    except (TypeError, ValueError):
        raise JaxpixError(f"key must be a PRNG key, jax.random.key(seed), got {key!r}") from None
    si = np.asarray(jax.random.randint(k1, (n,), 0, len(streets)))
    ci = np.asarray(jax.random.randint(k2, (n,), 0, len(colours)))
    bi = np.asarray(jax.random.randint(k3, (n,), 0, len(sbars)))
    sb = np.asarray(sbars, np.float32)[bi]
    x2 = np.asarray(jax.random.uniform(k4, (n,), minval=x2_range[0], maxval=x2_range[1]))
    x3 = np.asarray(jax.random.uniform(k5, (n,), minval=x3_range[0], maxval=x3_range[1]))
    pos = np.asarray(jax.random.uniform(k6, (n,), maxval=300.0))
    check_type("dyn", dyn, CarFollowing)
    vbar = real("the plant's vbar", dyn.vbar, "make_episodes takes one plant")
    if any(c is None or str(c).strip().lower() == "none" for c in colours):
        raise JaxpixError("an episode needs a leading car; give colours by name, not None")
    return Episodes(
        street=stack([get_street(streets[i]) for i in si]),
        leader=stack([get_leader(colours[i]) for i in ci]),
        sbar=jnp.asarray(sb),
        init=InitialState(sb - x2, vbar, vbar - x3, pos).broadcast(),
        vbar=jnp.float32(vbar),
    )


def check_episodes(episodes: Episodes, dyn: CarFollowing) -> None:
    """Episodes drawn for one plant must not run on another: their starts are physical
    speeds around that plant's cruise speed."""
    a, b = concrete(episodes.vbar), concrete(dyn.vbar)
    if a is not None and b is not None and not np.allclose(a, b, rtol=1e-5):
        raise JaxpixError(
            f"these episodes were drawn for a plant cruising at {float(a):g} m/s, not this "
            f"one's {float(b):g} m/s; build them with make_episodes(..., dyn=this plant)"
        )


def _terms(gain, camera, episodes, reference, sim: SimConfig, cost: CostConfig, dyn):
    ctrl = gain.controller(camera, cost.kind)

    def one(street, leader, sbar, init):
        d = dyn.replace(sbar=sbar)
        traj = simulate(Scene(camera, street, leader), d, ctrl, init, reference=reference,
                        config=sim)  # fmt: skip
        x2, x3 = traj.x[:, 1], traj.x[:, 2]
        return jnp.stack([
            jnp.mean(x2**2),
            cost.lam * jnp.mean(x3**2),
            cost.rho * jnp.mean((traj.u / d.force_max) ** 2),
            cost.collision_weight * jnp.mean(jax.nn.relu(cost.s_safe - traj.spacing) ** 2),
        ]), traj  # fmt: skip

    terms, trajs = jax.vmap(one)(episodes.street, episodes.leader, episodes.sbar, episodes.init)
    return jnp.mean(terms, axis=0), trajs


def check_tuning_args(gain, camera, episodes, reference, sim, cost, dyn, options=None):
    """Types of what ``tune``, ``evaluate`` and ``closed_loop_cost`` take (``episodes``: a
    list of Episodes), each refused in one line before any work."""
    gain_name(gain)
    check_type("camera", camera, Camera)
    for ep in episodes:
        check_type("episodes", ep, Episodes, "jaxpix.Episodes (make_episodes(...))")
    if reference is not None:
        check_reference_type(reference)
    check_type("sim", sim, SimConfig)
    kinds = (("cost", cost, CostConfig), ("dyn", dyn, CarFollowing),
             ("options", options, TuneOptions))  # fmt: skip
    for name, value, cls in kinds:
        if value is not None:
            check_type(name, value, cls)


def closed_loop_cost(gain, camera, episodes, reference, sim, cost, dyn=None):
    """The mean cost over ``episodes`` (jittable, differentiable in ``gain``)."""
    check_tuning_args(gain, camera, [episodes], reference, sim, cost, dyn)
    if cost is None:
        raise JaxpixError("cost must be a jaxpix.CostConfig, got None; e.g. CostConfig()")
    dyn = CarFollowing() if dyn is None else dyn
    check_episodes(episodes, dyn)
    terms, _ = _terms(gain, camera, episodes, reference, sim, cost, dyn)
    return jnp.sum(terms)


def autodiff_for(gain, autodiff: Autodiff | str | None = None, sim: SimConfig | None = None):
    """The differentiation mode (``Autodiff``) for tuning ``gain`` under ``sim``:
    ``autodiff`` itself, or for ``None`` forward mode up to ``FORWARD_MAX_PARAMS`` parameters
    and reverse mode above. The continuous mode's diffrax solve takes reverse mode only."""
    gain_name(gain)
    if sim is not None and not isinstance(sim, SimConfig):
        raise JaxpixError(f"sim must be a jaxpix.SimConfig or None, got {type(sim).__name__}")
    continuous = sim is not None and sim.mode is Mode.CONTINUOUS
    n = sum(int(np.size(leaf)) for leaf in jax.tree_util.tree_leaves(gain))
    if autodiff is not None:
        mode = as_enum(Autodiff, autodiff, "autodiff mode")
        if mode is Autodiff.FORWARD and continuous:
            raise JaxpixError(
                "forward mode needs the sampled simulation mode (the continuous mode's diffrax "
                "solve takes reverse mode only); use autodiff='reverse' or mode='sampled'"
            )
        if mode is Autodiff.FORWARD and n > FORWARD_LIMIT:
            raise JaxpixError(
                f"forward mode carries one tangent per parameter, {n} for this gain (at most "
                f"{FORWARD_LIMIT}); use autodiff='reverse' (--autodiff reverse), or leave it unset"
            )
        return mode
    return Autodiff.FORWARD if n <= FORWARD_MAX_PARAMS and not continuous else Autodiff.REVERSE


def forward_value_and_grad(fn, x):
    """``jax.value_and_grad(fn)(x)`` in forward mode: one ``jax.jvp`` per parameter of the
    pytree ``x``, vmapped over the basis directions (the value is computed once). ``fn``
    returns a scalar."""
    if not callable(fn):
        raise JaxpixError(f"fn must be a function of x, got {type(fn).__name__}")
    for leaf in jax.tree_util.tree_leaves(x):
        if not jnp.issubdtype(jnp.result_type(leaf), jnp.floating) or isinstance(leaf, bool):
            raise JaxpixError(
                f"forward_value_and_grad differentiates floating-point leaves, got {leaf!r:.40}; "
                "give floats (3.0, not 3)"
            )
    flat, unravel = ravel_pytree(x)
    f = lambda v: fn(unravel(v))  # noqa: E731
    out = jax.eval_shape(f, flat)
    if getattr(out, "shape", None) != ():
        raise JaxpixError(f"forward_value_and_grad needs a scalar function; this one returns {out}")
    tangent = lambda t: jax.jvp(f, (flat,), (t,))  # noqa: E731
    value, grads = jax.vmap(tangent, out_axes=(None, 0))(jnp.eye(flat.size, dtype=flat.dtype))
    return value, unravel(grads)


@functools.partial(jax.jit, static_argnames=("sim", "cost", "autodiff"))
def _loss_and_grad(theta, scale, camera, episodes, reference, dyn, weights, sim, cost,
                   autodiff: Autodiff = Autodiff.REVERSE):  # fmt: skip
    # ``weights`` (one per term) lets ``diagnose`` reuse this compilation term by term
    autodiff = as_enum(Autodiff, autodiff, "autodiff mode")
    reference = reference.with_autodiff(autodiff)

    def loss(th):
        g = jax.tree_util.tree_map(lambda t, s: t * s, th, scale)
        terms, _ = _terms(g, camera, episodes, reference, sim, cost, dyn)
        return jnp.sum(weights * terms)

    if autodiff is Autodiff.FORWARD:
        return forward_value_and_grad(loss, theta)
    return jax.value_and_grad(loss)(theta)


@functools.partial(jax.jit, static_argnames=("sim", "cost"))
def _loss(theta, scale, camera, episodes, reference, dyn, sim, cost):
    g = jax.tree_util.tree_map(lambda t, s: t * s, theta, scale)
    return closed_loop_cost(g, camera, episodes, reference, sim, cost, dyn)


@functools.partial(jax.jit, static_argnames=("sim", "cost"))
def _evaluate_run(gain, camera, episodes, reference, dyn, sim, cost):
    terms, trajs = _terms(gain, camera, episodes, reference, sim, cost, dyn)
    return terms, jax.vmap(summarize)(trajs, episodes.sbar)


def scales(gain):
    """Natural sizes of a gain's leaves: optimisation runs in leaf / scale."""
    # kd is in throttle seconds: K x 1 s is a derivative time of one second, the scale of the
    # loop's transients (a scale of a few throttle seconds left kd stuck near zero)
    size = {"k": PAPER_GAIN, "kp": PAPER_GAIN, "kd": PAPER_GAIN, "w": 1.0, "g": 1.0}
    return type(gain)(**{name: jnp.full_like(jnp.asarray(getattr(gain, name)), size[name])
                         for name in (f.name for f in dataclasses.fields(gain))})  # fmt: skip


@dataclasses.dataclass
class TuneResult:
    gain: object
    history: list  # dicts: step, cost, val_cost (when evaluated)
    best_val: float
    stopped: str  # why it stopped
    steps_run: int = 0  # gradient steps taken by this call (fewer than steps on resume)


@dataclasses.dataclass(frozen=True)
class TuneOptions:
    """How ``tune`` runs: ``steps`` Adam steps of size ``lr`` (in scaled units: each leaf over
    its natural size), a validation every ``eval_every`` steps, and an early stop after
    ``patience`` validations without improvement. ``autodiff``: the gradient's mode
    (``Autodiff``); ``None`` picks it by the gain's parameter count (``autodiff_for``)."""

    steps: int = 50
    lr: float = 0.05
    eval_every: int = 5
    patience: int = 4
    autodiff: Autodiff | None = None

    def __post_init__(self):
        if self.autodiff is not None:
            object.__setattr__(self, "autodiff", as_enum(Autodiff, self.autodiff, "autodiff mode"))
        for name in ("steps", "eval_every", "patience"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1:
                raise JaxpixError(f"{name} must be a whole number >= 1, got {v!r}")
        if not (
            isinstance(self.lr, numbers.Real)
            and not isinstance(self.lr, bool)
            and math.isfinite(self.lr)
            and self.lr > 0
        ):
            raise JaxpixError(f"the learning rate must be a positive number, got {self.lr}")


@dataclasses.dataclass
class _Progress:
    """Everything a tuning run carries from step to step (and checkpoints to resume)."""

    theta: object  # the gain in scaled units
    opt_state: object
    best: object
    best_val: float
    bad: int  # validations since the last improvement
    first: float | None  # the first training cost (the divergence test's reference)
    step: int
    history: list


def tune(
    gain,
    camera: Camera,
    train: Episodes,
    val: Episodes,
    *,
    reference,
    sim: SimConfig,
    cost: CostConfig | None = None,
    dyn: CarFollowing | None = None,
    options: TuneOptions | None = None,
    on_improve=None,
    progress: bool = True,
    state_dir=None,
    state_meta: dict | None = None,
    **moved,
) -> TuneResult:
    """Adam on ``gain``; returns the gain with the best validation cost. ``on_improve(gain,
    step)`` is called with every new best (to save it).

    With ``state_dir``, the run's whole state (parameters, Adam moments, best gain, patience
    counter, learning curve) is checkpointed with orbax at every validation, and a run started
    again on the same directory resumes from there; ``state_meta`` (JSON) describes the run and
    must match on resume."""
    if moved:
        unknown = sorted(set(moved) - {f.name for f in dataclasses.fields(TuneOptions)})
        if unknown:
            raise TypeError(f"tune() got an unexpected keyword argument {unknown[0]!r}")
        names = ", ".join(f"{k}=" for k in moved)
        raise JaxpixError(f"tune({names}...) moved into options=TuneOptions({names}...)")
    check_tuning_args(gain, camera, [train, val], reference, sim, cost, dyn, options)
    reference = OracleReference() if reference is None else reference  # as simulate takes it
    if state_dir is not None:
        check_output_dir(state_dir)
    cost, dyn, opts = cost or CostConfig(), dyn or CarFollowing(), options or TuneOptions()
    scene = Scene(camera, get_street("downtown"), get_leader("red"))
    for ep in (train, val):  # both sets' starts, on the settings every episode shares
        check_episodes(ep, dyn)
        check_inputs(scene, dyn, gain.controller(camera, cost.kind), ep.init, sim, reference)
    scale = scales(gain)
    unscale = lambda th: jax.tree_util.tree_map(lambda t, s: t * s, th, scale)  # noqa: E731
    opt = optax.adam(opts.lr)

    def val_loss(th):
        return float(_loss(th, scale, camera, val, reference, dyn, sim=sim, cost=cost))

    meta = {"kind": "tune-state", "gain": type(gain).__name__, "lr": opts.lr,
            "eval_every": opts.eval_every, **(state_meta or {})}  # fmt: skip
    run = _start(gain, scale, opt, val_loss, state_dir, meta)
    early = f"no validation gain in {opts.patience} checks"
    steps, stopped = opts.steps, f"reached {opts.steps} steps"
    if run.step >= steps:
        stopped = f"already at step {run.step} of {steps} (resumed)"
    elif run.bad >= opts.patience:
        stopped, steps = f"early stop at step {run.step}: {early}", 0
    steps_run = 0
    mode = autodiff_for(gain, opts.autodiff, sim)
    bar = tqdm(total=steps, initial=run.step, desc="tune", unit="step", disable=not progress)
    for step in range(run.step + 1, steps + 1):
        c, g = _loss_and_grad(run.theta, scale, camera, train, reference, dyn,
                              jnp.ones(len(TERMS)), sim=sim, cost=cost, autodiff=mode)  # fmt: skip
        c = float(c)
        run.first = c if run.first is None else run.first
        if not math.isfinite(c) or c > 1e3 * max(run.first, 1e-9):
            stopped = f"cost diverged at step {step} ({c:.3g}); kept the last good gain"
            break
        if not all(bool(jnp.all(jnp.isfinite(v))) for v in jax.tree_util.tree_leaves(g)):
            where = diagnose(unscale(run.theta), camera, train, reference, sim, cost, dyn, mode)
            stopped = f"non-finite gradient at step {step} in {where}; kept the last good gain"
            break
        run.theta, run.opt_state = _adam_update(opt, run.theta, run.opt_state, g)
        run.step, steps_run = step, steps_run + 1
        bar.update(1)
        bar.set_postfix(cost=f"{c:.4g}", best_val=f"{run.best_val:.4g}")
        entry = {"step": step, "cost": c}
        run.history.append(entry)
        if step % opts.eval_every == 0 or step == steps:
            if not _validate(run, entry, val_loss, on_improve, unscale):
                stopped = (f"validation cost not finite at step {step} ({entry['val_cost']}); "
                           "kept the last good gain")  # fmt: skip
                break
            if state_dir is not None:
                _save_state(state_dir, run, meta)
            if run.bad >= opts.patience:
                stopped = f"early stop at step {step}: {early}"
                break
    bar.close()
    return TuneResult(unscale(run.best), run.history, run.best_val, stopped, steps_run)


def _start(gain, scale, opt, val_loss, state_dir, meta) -> _Progress:
    """A fresh run from ``gain``, or the one checkpointed in ``state_dir``."""
    theta = jax.tree_util.tree_map(lambda g, s: jnp.asarray(g, jnp.float32) / s, gain, scale)
    opt_state = opt.init(theta)
    resumed = _restore_state(state_dir, theta, opt_state, meta)
    if resumed is not None:
        return resumed
    best_val = val_loss(theta)
    if not math.isfinite(best_val):
        raise JaxpixError("the validation cost of the initial gain is not finite; check inputs")
    history = [{"step": 0, "val_cost": best_val}]
    return _Progress(theta, opt_state, theta, best_val, 0, None, 0, history)


def _validate(run: _Progress, entry: dict, val_loss, on_improve, unscale) -> bool:
    """The validation cost into ``entry``; a new best is kept (and passed to ``on_improve``).
    False when the cost is not finite (the run must stop: it is no evidence either way)."""
    v = val_loss(run.theta)
    entry["val_cost"] = v
    if not math.isfinite(v):
        return False
    if v < run.best_val:
        run.best_val, run.best, run.bad = v, run.theta, 0
        if on_improve is not None:
            on_improve(unscale(run.best), run.step)
    else:
        run.bad += 1
    return True


@functools.partial(jax.jit, static_argnums=0)
def _adam_update(opt, theta, opt_state, grads):
    upd, opt_state = opt.update(grads, opt_state, theta)
    return optax.apply_updates(theta, upd), opt_state


def _save_state(directory, run: _Progress, meta) -> None:
    from jaxpix.checkpoints import save_checkpoint
    from jaxpix.files import write_json

    # the learning curve first, then the checkpoint (atomic): on resume, entries past the
    # checkpoint's step are dropped, so the two always agree
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_json(directory / "history.json", run.history, indent=None)
    scalars = jnp.asarray([run.best_val, run.bad, run.first], dtype=float)  # float64 under x64
    tree = {"theta": run.theta, "opt": run.opt_state, "best": run.best, "scalars": scalars}
    save_checkpoint(directory, run.step, tree, meta, max_to_keep=2)


def _restore_state(directory, theta, opt_state, meta) -> _Progress | None:
    from jaxpix.checkpoints import restore_checkpoint, resume_step

    if directory is None or (resume := resume_step(directory)) is None:
        return None
    like = {
        "theta": theta,
        "opt": opt_state,
        "best": theta,
        "scalars": jnp.zeros(3, dtype=float),
    }
    tree, step, _ = restore_checkpoint(
        directory, like, meta, step=resume, holds="a tuning run with settings",
        fix="resume it with its own settings or use a new output directory",
    )  # fmt: skip
    # orbax returns arrays committed to a device, which jit keys apart from the uncommitted
    # ones a fresh run passes: a resumed run would compile the whole loop again
    tree = jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)), tree)
    best_val, bad, first = (float(v) for v in np.asarray(tree["scalars"]))
    hist_file = Path(directory) / "history.json"
    history = json.loads(hist_file.read_text()) if hist_file.exists() else []
    history = [h for h in history if h["step"] <= step]
    return _Progress(tree["theta"], tree["opt"], tree["best"], best_val, int(bad), first, step,
                     history)  # fmt: skip


def diagnose(gain, camera, episodes, reference, sim, cost, dyn,
             autodiff: Autodiff = Autodiff.REVERSE) -> str:  # fmt: skip
    """Which cost terms have a non-finite gradient with respect to the gain."""
    ones = jax.tree_util.tree_map(jnp.ones_like, gain)
    bad = []
    for i, name in enumerate(TERMS):
        # the tuning step's own compiled function, with the other terms weighted out
        w = jnp.zeros(len(TERMS)).at[i].set(1.0)
        _, g = _loss_and_grad(gain, ones, camera, episodes, reference, dyn, w, sim=sim, cost=cost,
                              autodiff=autodiff)  # fmt: skip
        if not all(bool(jnp.all(jnp.isfinite(v))) for v in jax.tree_util.tree_leaves(g)):
            bad.append(name)
    return "the " + (", ".join(bad) if bad else "combined") + " term"


def evaluate(gain, camera, episodes, *, reference, sim, cost=None, dyn=None) -> dict:
    """Cost and closed-loop figures (means over the batch; collisions counted)."""
    check_tuning_args(gain, camera, [episodes], reference, sim, cost, dyn)
    cost = cost or CostConfig()
    dyn = dyn or CarFollowing()
    check_episodes(episodes, dyn)

    terms, s = _evaluate_run(gain, camera, episodes, reference, dyn, sim=sim, cost=cost)
    col = np.asarray(s.collided)
    finite = np.asarray(s.finite)
    ok = ~col & finite

    def mean(a):  # over the runs that neither collided nor left the floats
        a = np.asarray(a)[ok]
        a = a[np.isfinite(a)]  # a settling time is inf when the run never settled
        return float(a.mean()) if a.size else None

    return {
        "cost": float(np.sum(np.asarray(terms))),
        **{f"cost_{n}": float(v) for n, v in zip(TERMS, np.asarray(terms), strict=True)},
        "abs_steady_state_error_m": mean(np.abs(np.asarray(s.steady_state_error_m))),
        "settling_time_s": mean(s.settling_time_s),
        "settled_fraction": float(np.isfinite(np.asarray(s.settling_time_s))[ok].mean())
        if ok.any()
        else 0.0,
        "overshoot_m": mean(s.overshoot_m),
        "ultimate_bound_m": mean(s.ultimate_bound_m),
        "collisions": int(col.sum()),
        "non_finite_runs": int((~finite).sum()),
        "runs": int(col.size),
    }
