#!/bin/bash
# L128: the shipped model's whole lineage (rows A -> B2 -> B3, docs/synthesizer.md) at the
# paper's 128 px, the default widths: 8000 steps of the paper's objective on the paper's
# data, then the two control-aware stages of 4000 steps, then scored into runs/abl/eval.
# Every stage resumes from its directory and is skipped once its export exists, so running
# this again after a kill (or in a later session) continues where it stopped.
set -e
cd "$(dirname "$0")/../../.."  # the repository root
d=runs/l128
mkdir -p $d
jx=.venv/bin/jaxpix py=.venv/bin/python
# wall seconds of each stage's run, one line per invocation (a resumed stage adds a line; a
# failed one too, before the script stops). A run killed with the script leaves only its
# "start" line: close it by hand from its last checkpoint's time. Pauses are "pause -SECONDS".
timed() {
  local t0 rc=0
  t0=$(date +%s)
  echo "# $1 start $t0" >> $d/seconds.txt
  "${@:2}" || rc=$?
  echo "$1 $(( $(date +%s) - t0 ))" >> $d/seconds.txt
  return $rc
}
# a stage is done once its export is sealed (save_checkpoint writes the checksums last)
done_() { compgen -G "$d/$1-export/*/jaxpix-checksums.json" > /dev/null; }
# a later stage's export stands for the earlier ones (a checkout given only the newest
# export, in runs/l128, continues from it)
done_ a || done_ b2 || done_ b3 || {
  timed a nice -n 10 $jx train --config default-128 -o $d/a --steps 8000 --random-positions 11 \
    --schedule cosine --eval-every 250 --checkpoint-every 250 >> $d/a.log 2>&1
  $jx export $d/a -o $d/a-export
}
done_ b2 || done_ b3 || timed b2 nice -n 10 $py -m jaxpix.train.finetune -o $d/b2 --init $d/a-export \
  --steps 4000 --control 0.1 --background 1.0 --penalty huber --clip 1.5 --near-fraction 0.5 \
  --export $d/b2-export >> $d/b2.log 2>&1
done_ b3 || timed b3 nice -n 10 $py -m jaxpix.train.finetune -o $d/b3 --init $d/b2-export \
  --steps 4000 --lr 1e-4 --control 0.1 --plain-weight 0.25 --background 1.0 --penalty huber \
  --clip 1.5 --near-fraction 0.5 --seed 1 --export $d/b3-export >> $d/b3.log 2>&1
mins=$(awk '!/^#/ {t += $2} END {printf "%.1f", t / 60}' $d/seconds.txt)
nice -n 10 $py docs/ablation/eval_row.py L128-lineage $d/b3-export "$mins" \
  "B3's lineage (A -> B2 -> B3) at 128 px, the default widths" > $d/eval.log 2>&1
