#!/bin/bash
# issue 13, session 30: B3i-steps = B3g + 4000 more steps of B3g's stage (seed 6): does the
# flow-supervised objective keep improving with steps? Scored with
# docs/ablation/score.sh runs/b13 B3i-steps 91.9 NOTE (B3g's minutes as the prior); 10.6 min here, alone.
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3g.sh  # B3g, where this row starts
mkdir -p runs/b13
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b13/ckpt --init runs/b3g-export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --seed 6 --flow 0.003 --flow-snap 0.5 --export runs/b13/export > runs/b13/train.log 2>&1
