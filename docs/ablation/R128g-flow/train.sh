#!/bin/bash
# issue 13, session 36: row R128g-flow. R128-scratch's recipe (a fresh 128 px network, 8000
# steps of B3's objective, the same init key and seed) with the shipped B3g's flow term (the
# flow supervised by the renderer's geometry, 0.003 per pixel, snap 0.5). Asked by the warp
# reference at 128 px (warp_reference_128.md): at the paper's resolution a warp of the frame's
# car comes closer to the oracle than at 64 px. Resumable: run it again.
set -e
here=$(cd "$(dirname "$0")" && pwd)
# the XLA options this row was trained and scored under (the jaxpix command sets them too)
export XLA_FLAGS="${XLA_FLAGS:---xla_cpu_use_fusion_emitters=false --xla_cpu_enable_concurrency_optimized_scheduler=false --xla_cpu_experimental_ynn_fusion_type=individual_dot}"
exec "$here/../scratch.sh" 128 R128g-flow g --flow 0.003 --flow-snap 0.5
