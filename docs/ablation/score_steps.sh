#!/bin/bash
# The step-to-step noise of a row: score a finetune run's earlier kept checkpoints (DIR/ckpt
# keeps the last three) as rows NAME-stepN into runs/abl/eval, beside the row itself (its last
# step, scored by score.sh). Each step is exported alone, from a copy of DIR/ckpt that holds
# only that step. About 3 minutes a step here. Usage: score_steps.sh DIR NAME PRIOR STAGE_MIN
# (PRIOR: the minutes before the stage; STAGE_MIN: the stage's own, prorated by step).
set -e
[ $# -eq 4 ] || { echo "usage: score_steps.sh DIR NAME PRIOR STAGE_MIN" >&2; exit 2; }
dir=$1 name=$2 prior=$3 stage=$4
here=$(cd "$(dirname "$0")" && pwd)
cd "$here/../.."  # the repository root
steps=$(ls "$dir/ckpt" | grep -E '^[0-9]+$' | sort -n)
last=$(echo "$steps" | tail -1)
[ "$(echo "$steps" | wc -w)" -ge 2 ] || { echo "error: $dir/ckpt keeps no step before the last; nothing to score" >&2; exit 2; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for s in $steps; do
  [ "$s" = "$last" ] && continue
  mkdir -p "$tmp/$s" && cp -r "$dir/ckpt/$s" "$tmp/$s/"
  [ -f "$dir/ckpt/log.jsonl" ] && cp "$dir/ckpt/log.jsonl" "$tmp/$s/"
  rm -rf "$dir/export$s"
  .venv/bin/jaxpix export "$tmp/$s" -o "$dir/export$s" > /dev/null
  m=$(python3 -c "print(round($prior + $stage * $s / $last, 1))")
  nice -n 5 .venv/bin/python "$here/eval_row.py" "$name-step$s" "$dir/export$s" "$m" \
    "$name's stage at step $s of $last (a check of step-to-step noise, not a training row)" \
    > "$dir/eval$s.log" 2>&1
done
