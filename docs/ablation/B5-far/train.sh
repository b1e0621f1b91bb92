#!/bin/bash
# issue 13, session 20: B5 = B4 + 4000 steps, control weight 0.3 (0.1 before) and a quarter of
# the samples near s̄ (half before), so more of them at the far spacings (30-80 m) where the
# learned force at s̄ >= 20 m falls short of the oracle's and the road-speed loop runs away
cd "$(dirname "$0")/../../.."  # the repository root
nice -n 19 .venv/bin/python -m jaxpix.train.finetune -o runs/b5/ckpt --init runs/b4/export \
  --steps 4000 --lr 1e-4 --control 0.3 --plain-weight 0.25 --background 1.0 --penalty huber \
  --clip 1.5 --near-fraction 0.25 --extra-streets 400 --seed 3 --export runs/b5/export \
  > runs/b5/train.log 2>&1
