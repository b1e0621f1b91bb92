#!/bin/bash
# issue 13, session 29: B3c-deadzone = B3 + 4000 steps of B3's objective with a flow dead zone of 0.02 (0.64 px).
# 12.1 (partly beside other jobs) min here. Scored with docs/ablation/score.sh runs/b7 B3c-deadzone 77 NOTE.
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
mkdir -p runs/b7
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b7/ckpt --init runs/b3-export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --seed 4 --flow-deadzone 0.02 --export runs/b7/export > runs/b7/train.log 2>&1
