#!/bin/bash
# issue 13, session 22: R64, the resolution row's control: a fresh 64 px network (width 0.25,
# zero head: the identity warp) trained 8000 steps on B3's objective from scratch, as R128.
cd /work/main
[ -d runs/r64/init ] || .venv/bin/python -c "
import jax, jaxpix as jp
from jaxpix.checkpoints import save_checkpoint
cfg = jp.SynthConfig(size=64, width_mult=0.25, name='r64')
s = jp.Synthesizer.init(cfg, jax.random.key(64))
save_checkpoint('runs/r64/init', 0, s.params, {**cfg.to_meta(), 'kind': 'params'})
"
nice -n 10 .venv/bin/python -m jaxpix.train.finetune -o runs/r64/ckpt --init runs/r64/init \
  --steps 8000 --lr 2e-4 --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber \
  --clip 1.5 --near-fraction 0.5 --seed 6 --export runs/r64/export >> runs/r64/train.log 2>&1
secs=$(tail -1 runs/r64/train.log | python3 -c 'import json,sys; print(json.loads(sys.stdin.read())["seconds"])')
mins=$(python3 -c "print(round($secs / 60, 1))")
nice -n 10 .venv/bin/python docs/ablation/eval_row.py R64-scratch runs/r64/export "$mins" \
  "a fresh 64 px network, 8000 steps of B3's objective from scratch (no paper-objective pretraining)" \
  > runs/r64/eval.log 2>&1
