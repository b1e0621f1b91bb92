#!/bin/bash
# issue 13, session 22: the resolution rows. A fresh SIZE px network (width 0.25, zero head:
# it starts as the identity warp) trained 8000 steps on B3's objective from scratch, then
# scored into runs/abl/eval as NAME. Resumable: run it again.
# Usage: scratch.sh SIZE NAME [TAG FINETUNE_ARGS...]: TAG names the run directory runs/rSIZETAG;
# the finetune arguments after it are added to B3's (the network's init key stays SIZE).
set -e
size=$1 name=$2 tag=${3:-}
shift $(($# < 3 ? $# : 3))
dir=runs/r$size$tag
here=$(cd "$(dirname "$0")" && pwd)
cd "$here/../.."  # the repository root
mkdir -p $dir
[ -d $dir/init ] || .venv/bin/python -c "
import jax, jaxpix as jp
from jaxpix.checkpoints import save_checkpoint
cfg = jp.SynthConfig(size=$size, width_mult=0.25, name='r$size$tag')
s = jp.Synthesizer.init(cfg, jax.random.key($size))
save_checkpoint('$dir/init', 0, s.params, {**cfg.to_meta(), 'kind': 'params'})
"
nice -n 10 .venv/bin/python -m jaxpix.train.finetune -o $dir/ckpt --init $dir/init \
  --steps 8000 --lr 2e-4 --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber \
  --clip 1.5 --near-fraction 0.5 --seed 6 "$@" --export $dir/export >> $dir/train.log 2>&1
"$here/score.sh" $dir "$name" 0 \
  "a fresh $size px network, 8000 steps of B3's objective${*:+ + $*} from scratch (no paper-objective pretraining)"
