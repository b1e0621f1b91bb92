#!/bin/bash
# issue 13, session 34: two more members for the output ensemble, each the shipped B3g + 4000
# steps of B3g's stage (as row B3i, other seeds); then the ensemble scored against them.
cd "$(dirname "$0")/../../.."  # the repository root
mkdir -p runs/e34
for seed in 21 22; do
  .venv/bin/python -m jaxpix.train.finetune -o runs/e34/ck$seed --init jaxpix/assets/synth-default \
    --steps 4000 --lr 1e-4 --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber \
    --clip 1.5 --near-fraction 0.5 --seed $seed --flow 0.003 --flow-snap 0.5 \
    --export runs/e34/ex$seed > runs/e34/train$seed.log 2>&1 || exit 1
done
.venv/bin/python docs/ablation/E-ensemble/ensemble.py runs/e34/score jaxpix/assets/synth-default \
  runs/e34/ex21 runs/e34/ex22 > runs/e34/score.log 2>&1
