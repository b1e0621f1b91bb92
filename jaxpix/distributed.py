"""Sweeps beyond one machine, on JAX's own distributed runtime (``jax.distributed``).

Start one process per host (or several on one machine), each with the same coordinator
address, the process count and its own id. ``jaxpix.sweep`` then sees every process's devices
as one mesh: each process renders and integrates the share of the initial conditions that
lands on its own devices, and the shares are gathered once at the end (every process gets
the whole result; the CLI writes it from process 0). On CPU, the gather needs gloo collectives,
which ``initialize`` selects.

    jaxpix sweep ... --coordinator host0:12345 --processes 2 --process-id 0   # on host0
    jaxpix sweep ... --coordinator host0:12345 --processes 2 --process-id 1   # on host1
"""

from __future__ import annotations

import re

import jax

from jaxpix.errors import JaxpixError

_ADDRESS = re.compile(r"^[A-Za-z0-9.\-_\[\]:]+:(\d{1,5})$")


def check_address(coordinator: str) -> str:
    """``coordinator`` if it reads host:port (port 1-65535), else a one-line ``JaxpixError``."""
    m = _ADDRESS.match(str(coordinator))
    if not m or not 0 < int(m.group(1)) < 65536:
        raise JaxpixError(f"must be host:port, e.g. 10.0.0.1:12345, got {coordinator!r}")
    return coordinator


def initialize(coordinator: str, processes: int, process_id: int) -> None:
    """Join a run of ``processes`` processes as number ``process_id`` (0 is the one that also
    coordinates, at ``coordinator`` = "host:port"). Call before any other JAX work."""
    try:
        check_address(coordinator)
    except JaxpixError as e:
        raise JaxpixError(f"the coordinator {e}") from None
    if not (isinstance(processes, int) and processes >= 1):
        raise JaxpixError(f"processes must be a whole number >= 1, got {processes!r}")
    if not (isinstance(process_id, int) and 0 <= process_id < processes):
        raise JaxpixError(
            f"process id must be in 0..{processes - 1} for {processes} processes, "
            f"got {process_id!r}"
        )
    # cross-process collectives on CPU devices (a no-op for GPU and TPU backends)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(
            coordinator_address=coordinator, num_processes=processes, process_id=process_id
        )
    except Exception as e:  # unreachable coordinator, port in use, mismatched flags
        msg = str(e).strip().splitlines()[0][:200] if str(e).strip() else type(e).__name__
        raise JaxpixError(
            f"cannot join the distributed run at {coordinator} as process {process_id} of "
            f"{processes} ({msg}); start process 0 first and give every process the same "
            "--coordinator and --processes"
        ) from None
