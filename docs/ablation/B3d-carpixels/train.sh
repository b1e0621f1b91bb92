#!/bin/bash
# issue 13, session 29: B3d-carpixels = B3 + 4000 steps of B3's objective + the car-pixel L1 and the error-image L1 (0.05 each).
# 16.3 (partly beside other jobs) min here. Scored with docs/ablation/score.sh runs/b8 B3d-carpixels 77 NOTE.
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
mkdir -p runs/b8
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b8/ckpt --init runs/b3-export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --seed 4 --car 0.05 --error-image 0.05 --export runs/b8/export > runs/b8/train.log 2>&1
