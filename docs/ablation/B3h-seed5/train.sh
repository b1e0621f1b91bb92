#!/bin/bash
# issue 13, session 30: B3h-seed5 = B3g-snap0.5 with another seed (5 against 4): is B3g's gain seed luck?
# 12.2 min here (alone). Scored with docs/ablation/score.sh runs/b12 B3h-seed5 77 NOTE.
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
mkdir -p runs/b12
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b12/ckpt --init runs/b3-export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --seed 5 --flow 0.003 --flow-snap 0.5 --export runs/b12/export > runs/b12/train.log 2>&1
