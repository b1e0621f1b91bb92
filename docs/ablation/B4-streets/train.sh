#!/bin/bash
# issue 13, session 20: B4 = B3 (shipped) + 4000 steps of B3's objective on 400 extra
# training-style streets instead of 60 (the held-out control term plateaued at 0.043 against
# 0.02 on training streets: a generalization gap, so more street diversity, one change)
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
nice -n 19 .venv/bin/python -m jaxpix.train.finetune -o runs/b4/ckpt --init runs/b3-export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --extra-streets 400 --seed 2 --export runs/b4/export \
  > runs/b4/train.log 2>&1
