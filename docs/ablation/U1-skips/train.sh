#!/bin/bash
# issue 13, session 35: row U1-skips. The shipped B3g with U-Net skip connections added
# (SynthConfig.skips; zero weights, so the same function) + 4000 steps of B3g's own stage,
# seed 21 (E-ensemble's E21 is the same run without skips). Resumable: run it again.
set -e
here=$(cd "$(dirname "$0")" && pwd)
cd "$here/../../.."  # the repository root
# the XLA options these rows were trained and scored under (the jaxpix command sets them too)
export XLA_FLAGS="${XLA_FLAGS:---xla_cpu_use_fusion_emitters=false --xla_cpu_enable_concurrency_optimized_scheduler=false --xla_cpu_experimental_ynn_fusion_type=individual_dot}"
d=runs/u35/s21
mkdir -p $d
nice -n 10 .venv/bin/python -m jaxpix.train.finetune -o $d/ckpt \
  --init jaxpix/assets/synth-default --steps 4000 --lr 1e-4 --control 0.1 --plain-weight 0.25 \
  --background 1.0 --penalty huber --clip 1.5 --near-fraction 0.5 --seed 21 --flow 0.003 \
  --flow-snap 0.5 --skips --export $d/export >> $d/train.log 2>&1
"$here/../score.sh" $d U1-skips 91.9 \
  "B3g with U-Net skip connections added (zero weights: the same function) + 4000 steps of B3g's stage (seed 21, as E21 without skips)"
