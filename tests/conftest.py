"""Test-session settings: compiling is most of this suite's time.

* XLA's CPU backend generates code at LLVM optimization level 0 (``XLA_FLAGS``, added to
  the user's unless they set a level): for a 16 px oracle loop, 49 % less compile time for
  its forward pass, 38 % for its gradient and 18 % for its forward-mode derivative (the
  default suite: 378 s against 535 s on this project's 2-core machine). XLA's graph passes
  are the same; floating-point contraction into fused multiply-adds is not, so results can
  move in the last bits (tolerances allow it). The programs run slower, which the tests'
  tiny sizes do not feel.
* XLA's CPU backend runs with the ``jaxpix`` command's options (``jaxpix.cli.XLA_CPU_FLAGS``,
  where jaxlib is a version they were measured on): the older elemental fusion emitters
  (for the 16 px oracle loop's gradient 6-8 s of compile time against 11-14 s with the
  newer MLIR emitters; the default suite: 338 s against 667 s before this and the loop's
  observation traced once, ``closedloop._observe``, on this project's 2-core machine), XLA's
  plain scheduler and YNNPACK for dot products only (docs/speed.md).
* JAX's default, partitionable threefry compiles 3-4x slower on this backend than the
  classic one (20 parameter draws: 8.6 s against 2.4 s), and nearly every test draws random
  numbers inside a compiled function. The tests assert properties that hold for any random
  stream, so they run with the classic one.

All three go through environment variables, so the command-line and multi-process tests' child
processes inherit them. ``JAXPIX_TEST_XLA_DEFAULTS=1`` runs at JAX's and XLA's defaults (as
``.ci/run`` runs the slow end-to-end set). The library itself leaves these settings alone.
"""

import os

if os.environ.get("JAXPIX_TEST_XLA_DEFAULTS") == "1":
    os.environ["JAXPIX_XLA_DEFAULTS"] = "1"  # the command's child processes too
else:
    if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
        level = "--xla_backend_optimization_level=0"
        os.environ["XLA_FLAGS"] = " ".join(filter(None, [os.environ.get("XLA_FLAGS"), level]))
    os.environ.setdefault("JAX_THREEFRY_PARTITIONABLE", "0")
    import jax

    # the environment variable only counts where jax was not imported yet (a plugin may have)
    jax.config.update("jax_threefry_partitionable", os.environ["JAX_THREEFRY_PARTITIONABLE"] != "0")
    import jaxlib

    from jaxpix.cli import command_xla_flags  # the command's own options (backend not started)

    flags = command_xla_flags(os.environ, jaxlib.__version__)
    if flags is not None:
        os.environ["XLA_FLAGS"] = flags
