#!/bin/bash
# issue 13, session 29: B3f-flow10 = B3e's stage with the flow term at 0.03 per pixel (ten times).
# 19.4 (beside B3c's scoring) min here. Scored with docs/ablation/score.sh runs/b10 B3f-flow10 77 NOTE.
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
mkdir -p runs/b10
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b10/ckpt --init runs/b3-export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --seed 4 --flow 0.03 --flow-snap 0.7 --export runs/b10/export > runs/b10/train.log 2>&1
