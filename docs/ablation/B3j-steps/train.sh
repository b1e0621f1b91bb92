#!/bin/bash
# issue 13, session 30: B3j-steps = B3i + 4000 more steps of B3g's stage (seed 7): B3i gained in
# the loop and in ε2 and lost in the sign; does the trend go on? Needs runs/b13/export
# (docs/ablation/B3i-steps/train.sh). Scored with
# docs/ablation/score.sh runs/b14 B3j-steps 102.5 NOTE (B3i's minutes as the prior); 10.2 min here, alone.
cd "$(dirname "$0")/../../.."  # the repository root
[ -d runs/b13/export ] || bash docs/ablation/B3i-steps/train.sh
mkdir -p runs/b14
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b14/ckpt --init runs/b13/export --steps 4000 --lr 1e-4 \
  --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber --clip 1.5 \
  --near-fraction 0.5 --seed 7 --flow 0.003 --flow-snap 0.5 --export runs/b14/export > runs/b14/train.log 2>&1
