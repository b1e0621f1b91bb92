#!/bin/bash
# issue 13, session 32: weight averages (model soups) of B3g's stage and its continuations, no
# training: `jaxpix average` of kept checkpoints, each scored as a row. Needs the runs of
# B3g-snap0.5, B3h-seed5, B3i-steps and B3j-steps (their train.sh) and their kept steps
# 3500 and 3750 exported as runs/bNN/exportSTEP (as docs/ablation/score_steps.sh exports them,
# without scoring them: `jaxpix export` of a copy of runs/bNN/ckpt holding only that step).
# Scored with: python docs/ablation/eval_row.py NAME runs/soup/NAME MINUTES NOTE
# (MINUTES: the members' training from scratch, each stage counted once: S1 104.1, S2 91.9,
# S3 112.7, S4 and S5 124.9).
set -e
cd "$(dirname "$0")/../../.."  # the repository root
avg() { out=$1; shift; .venv/bin/jaxpix average "$@" -o "runs/soup/$out"; }
avg S1-seeds runs/b11/export runs/b12/export
avg S2-swa runs/b11/export3500 runs/b11/export3750 runs/b11/export
avg S3-lineage runs/b11/export runs/b13/export runs/b14/export
avg S4-four runs/b11/export runs/b12/export runs/b13/export runs/b14/export
all=(); for r in b11 b12 b13 b14; do all+=(runs/$r/export3500 runs/$r/export3750 runs/$r/export); done
avg S5-all12 "${all[@]}"
