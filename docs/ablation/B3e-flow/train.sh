#!/bin/bash
# issue 13, session 29: B3e-flow = B3 + 4000 steps of B3's objective + the flow's supervision by the geometry (0.003 per pixel, snap 0.7).
# 14.0 (partly beside other jobs) min here. Scored with docs/ablation/score.sh runs/b9 B3e-flow 77 NOTE.
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
mkdir -p runs/b9
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b9/ckpt --init runs/b3-export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --seed 4 --flow 0.003 --flow-snap 0.7 --export runs/b9/export > runs/b9/train.log 2>&1
