#!/bin/bash
# issue 13, session 22: B6 = B3 (shipped) grown to width 0.5, at most 256 channels
# ([8..256], 3.5 M parameters, the same function: Net2WiderNet) + 4000 steps of B3's
# objective. 20.6 min here, beside other jobs. (A B7 at width 0.75 was started the same way
# and stopped at step 900 when B3b showed what the width adds.)
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
nice -n 5 .venv/bin/python -m jaxpix.train.finetune -o runs/b6/ckpt --init runs/b3-export --width-mult 0.5 \
  --max-width 256 --steps 4000 --lr 1e-4 --control 0.1 --plain-weight 0.25 --background 1.0 \
  --penalty huber --clip 1.5 --near-fraction 0.5 --seed 4 --export runs/b6/export \
  > runs/b6/train.log 2>&1
