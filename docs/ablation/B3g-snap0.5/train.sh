#!/bin/bash
# issue 13, session 29: B3g-snap0.5 = B3e's stage with the flow target's snap at 0.5 (B3e: 0.7).
# 14.9 min here (partly beside other jobs). Scored with docs/ablation/score.sh runs/b11 B3g-snap0.5 77 NOTE.
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
mkdir -p runs/b11
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b11/ckpt --init runs/b3-export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --seed 4 --flow 0.003 --flow-snap 0.5 --export runs/b11/export > runs/b11/train.log 2>&1
# Rows B3g-step3500 and B3g-step3750 (the step-to-step noise check): runs/b11/ckpt's kept
# checkpoints 3500 and 3750, scored with docs/ablation/score_steps.sh runs/b11 B3g 77 14.9.
