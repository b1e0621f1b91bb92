#!/bin/bash
# issue 13, session 22: the resolution rows. A fresh SIZE px network (width 0.25, zero head:
# it starts as the identity warp) trained 8000 steps on B3's objective from scratch, then
# scored into runs/abl/eval as NAME. Resumable: run it again. Usage: scratch.sh SIZE NAME
set -e
size=$1 name=$2 dir=runs/r$1
cd /work/main
mkdir -p $dir
[ -d $dir/init ] || .venv/bin/python -c "
import jax, jaxpix as jp
from jaxpix.checkpoints import save_checkpoint
cfg = jp.SynthConfig(size=$size, width_mult=0.25, name='r$size')
s = jp.Synthesizer.init(cfg, jax.random.key($size))
save_checkpoint('$dir/init', 0, s.params, {**cfg.to_meta(), 'kind': 'params'})
"
nice -n 10 .venv/bin/python -m jaxpix.train.finetune -o $dir/ckpt --init $dir/init \
  --steps 8000 --lr 2e-4 --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber \
  --clip 1.5 --near-fraction 0.5 --seed 6 --export $dir/export >> $dir/train.log 2>&1
# training time over every process of a resumed run: finetune's clock now continues at a
# resume; in older logs it restarted, so "seconds" fell back: sum each stretch's last value
secs=$(python3 -c '
import json, sys
t = [json.loads(l)["seconds"] for l in open(sys.argv[1])]
print(sum(a for a, b in zip(t, t[1:] + [0.0]) if b < a))' $dir/ckpt/log.jsonl)
nice -n 10 .venv/bin/python docs/ablation/eval_row.py "$name" $dir/export \
  "$(python3 -c "print(round($secs / 60, 1))")" \
  "a fresh $size px network, 8000 steps of B3's objective from scratch (no paper-objective pretraining)" \
  > $dir/eval.log 2>&1
