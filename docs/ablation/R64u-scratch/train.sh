#!/bin/bash
# issue 13, session 35: row R64u-scratch, the architecture's control for R64-scratch: a fresh
# 64 px network with U-Net skip connections (SynthConfig.skips), 8000 steps of B3's objective
# from scratch with R64-scratch's recipe, init key and seed. Resumable: run it again.
set -e
here=$(cd "$(dirname "$0")" && pwd)
cd "$here/../../.."  # the repository root
# the XLA options these rows were trained and scored under (the jaxpix command sets them too)
export XLA_FLAGS="${XLA_FLAGS:---xla_cpu_use_fusion_emitters=false --xla_cpu_enable_concurrency_optimized_scheduler=false --xla_cpu_experimental_ynn_fusion_type=individual_dot}"
d=runs/u35/r64u
mkdir -p $d
[ -d $d/init ] || .venv/bin/python -c "
import jax, jaxpix as jp
from jaxpix.checkpoints import save_checkpoint
cfg = jp.SynthConfig(size=64, width_mult=0.25, name='r64u', skips=True)
s = jp.Synthesizer.init(cfg, jax.random.key(64))
save_checkpoint('$d/init', 0, s.params, {**cfg.to_meta(), 'kind': 'params'})
"
nice -n 10 .venv/bin/python -m jaxpix.train.finetune -o $d/ckpt --init $d/init \
  --steps 8000 --lr 2e-4 --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber \
  --clip 1.5 --near-fraction 0.5 --seed 6 --export $d/export >> $d/train.log 2>&1
"$here/../score.sh" $d R64u-scratch 0 \
  "a fresh 64 px network with U-Net skips, 8000 steps of B3's objective from scratch (R64-scratch's recipe and seed)"
