#!/bin/bash
# issue 13, session 22: B3b = B3 + 4000 steps of B3's objective at B3's width 0.25: the
# width row's control (the same seed and stream as B6). 8.2 min here.
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b3b/ckpt --init runs/b3-export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --seed 4 --export runs/b3b/export > runs/b3b/train.log 2>&1
