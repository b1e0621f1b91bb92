#!/bin/bash
# issue 13, session 35: row E21-seed21, U1-skips's control (the same run without skips):
# E-ensemble's member E21 (B3g + 4000 steps of B3g's stage, seed 21), scored as a row.
set -e
here=$(cd "$(dirname "$0")" && pwd)
cd "$here/../../.."  # the repository root
# the XLA options these rows were trained and scored under (the jaxpix command sets them too)
export XLA_FLAGS="${XLA_FLAGS:---xla_cpu_use_fusion_emitters=false --xla_cpu_enable_concurrency_optimized_scheduler=false --xla_cpu_experimental_ynn_fusion_type=individual_dot}"
[ -d runs/e34/ex21 ] || bash docs/ablation/E-ensemble/train.sh
mkdir -p runs/u35/e21
ln -sfn ../../e34/ck21 runs/u35/e21/ckpt && ln -sfn ../../e34/ex21 runs/u35/e21/export
"$here/../score.sh" runs/u35/e21 E21-seed21 91.9 \
  "B3g + 4000 steps of B3g stage, seed 21 (E-ensemble E21; the control for U1-skips)"
