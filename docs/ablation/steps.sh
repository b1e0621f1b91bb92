#!/bin/bash
# Rows R64b and R128b: a scratch row (runs/rSIZE, scratch.sh) trained 8000 more steps of B3's
# objective at B3's last-stage rate (1e-4), so that it has B3's 16,000 steps in all without
# the paper-objective pretraining; then scored into runs/abl/eval as NAME. PRIOR: the scratch
# row's own minutes. Resumable: run it again. Usage: steps.sh SIZE NAME PRIOR
set -e
size=$1 name=$2 prior=$3 dir=runs/r$1b
here=$(cd "$(dirname "$0")" && pwd)
cd "$here/../.."  # the repository root
mkdir -p $dir
nice -n 10 .venv/bin/python -m jaxpix.train.finetune -o $dir/ckpt --init runs/r$size/export \
  --steps 8000 --lr 1e-4 --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber \
  --clip 1.5 --near-fraction 0.5 --seed 7 --export $dir/export >> $dir/train.log 2>&1
"$here/score.sh" $dir "$name" "$prior" \
  "R$size + 8000 steps of B3's objective at lr 1e-4 (16,000 in all, no paper-objective pretraining)"
