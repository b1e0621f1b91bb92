#!/bin/bash
# R128b: R128 (a fresh 128 px network, 8000 steps of B3's objective) trained 8000 more steps
# at B3's last-stage rate (1e-4), so that it has B3's 16,000 steps in all, without the
# paper-objective pretraining; then scored into runs/abl/eval. Resumable: run it again.
set -e
cd /work/main
dir=runs/r128b
mkdir -p $dir
nice -n 10 .venv/bin/python -m jaxpix.train.finetune -o $dir/ckpt --init runs/r128/export \
  --steps 8000 --lr 1e-4 --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber \
  --clip 1.5 --near-fraction 0.5 --seed 7 --export $dir/export >> $dir/train.log 2>&1
secs=$(python3 -c '
import json, sys
t = [json.loads(l)["seconds"] for l in open(sys.argv[1])]
print(sum(a for a, b in zip(t, t[1:] + [0.0]) if b < a))' $dir/ckpt/log.jsonl)
# minutes from scratch: R128's own training (53 min alone) plus this stage's
nice -n 10 .venv/bin/python docs/ablation/eval_row.py R128b-steps $dir/export \
  "$(python3 -c "print(round(53 + $secs / 60, 1))")" \
  "R128 + 8000 steps of B3's objective at lr 1e-4 (16,000 in all, no paper-objective pretraining)" \
  > $dir/eval.log 2>&1
