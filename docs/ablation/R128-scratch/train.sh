#!/bin/bash
# issue 13, session 22: the resolution row. R128 = a fresh 128 px network (width 0.25, zero
# head: it starts as the identity warp) trained 8000 steps on B3's objective from scratch.
# Its control is R64, the same at 64 px (to run after). Resumable: run this script again.
cd /work/main
[ -d runs/r128/init ] || .venv/bin/python -c "
import jax, jaxpix as jp
from jaxpix.checkpoints import save_checkpoint
cfg = jp.SynthConfig(size=128, width_mult=0.25, name='r128')
s = jp.Synthesizer.init(cfg, jax.random.key(128))
save_checkpoint('runs/r128/init', 0, s.params, {**cfg.to_meta(), 'kind': 'params'})
"
nice -n 19 .venv/bin/python -m jaxpix.train.finetune -o runs/r128/ckpt --init runs/r128/init \
  --steps 8000 --lr 2e-4 --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber \
  --clip 1.5 --near-fraction 0.5 --seed 6 --export runs/r128/export >> runs/r128/train.log 2>&1
