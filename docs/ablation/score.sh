#!/bin/bash
# Score a finetune run's export into runs/abl/eval as row NAME, its minutes being PRIOR (the
# training it started from) plus the run's own: finetune's clock continues at a resume, but in
# older logs it restarted, so "seconds" fell back; each stretch's last value is summed.
# Usage: score.sh DIR NAME PRIOR NOTE (DIR holds ckpt/log.jsonl and export/)
set -e
dir=$1 name=$2 prior=$3 note=$4
here=$(cd "$(dirname "$0")" && pwd)
cd "$here/../.."  # the repository root
secs=$(python3 -c '
import json, sys
t = [json.loads(l)["seconds"] for l in open(sys.argv[1])]
print(sum(a for a, b in zip(t, t[1:] + [0.0]) if b < a))' $dir/ckpt/log.jsonl)
nice -n 10 .venv/bin/python docs/ablation/eval_row.py "$name" $dir/export \
  "$(python3 -c "print(round($prior + $secs / 60, 1))")" "$note" > $dir/eval.log 2>&1
