"""Test-session settings: compiling is most of this suite's time.

* XLA's CPU backend generates code at LLVM optimization level 0 (``XLA_FLAGS``, added to
  the user's unless they set a level): for a 16 px oracle loop, 49 % less compile time for
  its forward pass, 38 % for its gradient and 18 % for its forward-mode derivative (the
  default suite: 378 s against 535 s on this project's 2-core machine). XLA's graph passes
  are the same; floating-point contraction into fused multiply-adds is not, so results can
  move in the last bits (tolerances allow it). The programs run slower, which the tests'
  tiny sizes do not feel.
* XLA's CPU backend emits its fusions with the older elemental emitters, as the ``jaxpix``
  command does (``jaxpix.cli.XLA_CPU_FLAGS``, where jaxlib is a version they were measured
  on): for the 16 px oracle loop's gradient 6-8 s of compile time against 11-14 s with the
  newer MLIR emitters (the default suite: 382 s against 614 s with both this and the shared
  trace of the loop's observation, ``closedloop._observe``).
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
    from importlib.metadata import version

    import jax

    from jaxpix.cli import command_xla_flags  # the command's own options (backend not started)

    flags = command_xla_flags(os.environ, version("jaxlib"))
    if flags is not None:
        os.environ["XLA_FLAGS"] = flags

    # the environment variable only counts where jax was not imported yet (a plugin may have)
    jax.config.update("jax_threefry_partitionable", os.environ["JAX_THREEFRY_PARTITIONABLE"] != "0")


def _shared_compilation_cache():
    """One compilation cache for this test run, shared by the xdist workers and the child
    processes of the command-line and multi-process tests (an environment variable they
    inherit): a program compiled in one process is loaded, not compiled again, in another.
    It starts empty on every run (a fresh directory, removed at the end), so every program is
    still compiled once per run; a user's own cache setting is left alone."""
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return None
    import tempfile

    path = tempfile.mkdtemp(prefix="jaxpix-test-xla-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = path
    import jax

    jax.config.update("jax_compilation_cache_dir", path)
    return path


_CACHE_DIR = _shared_compilation_cache()


def pytest_unconfigure(config):
    # the process that made the directory removes it, after its workers have stopped
    if _CACHE_DIR is not None and not hasattr(config, "workerinput"):
        import shutil

        shutil.rmtree(_CACHE_DIR, ignore_errors=True)
