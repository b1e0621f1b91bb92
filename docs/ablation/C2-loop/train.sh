#!/bin/bash
# issue 13, session 22: C2 = B3 (shipped) + 40 closed-loop steps with the fixes row C's note
# proposed: forces compared clipped to 1.5 throttle, B3's objective as the image anchor
cd "$(dirname "$0")/../../.."  # the repository root
bash docs/ablation/b3.sh  # B3, where this row starts
nice -n 5 .venv/bin/python -m jaxpix.train.closedloop -o runs/c2/ckpt --init runs/b3-export --steps 40 --episodes 8 \
  --duration 15 --u-clip 1.5 --anchor 1.0 --anchor-control 0.1 --anchor-background 1.0 \
  --anchor-plain-weight 0.25 --anchor-penalty huber --anchor-clip 1.5 --seed 5 \
  --export runs/c2/export > runs/c2/train.log 2>&1
secs=$(tail -1 runs/c2/train.log | python3 -c 'import json,sys; print(json.loads(sys.stdin.read())["seconds"])')
mins=$(python3 -c "print(round(77 + $secs / 60, 1))")
nice -n 5 .venv/bin/python docs/ablation/eval_row.py C2-loop runs/c2/export "$mins" \
  "B3 + 40 closed-loop steps (8 episodes of 15 s at 10 fps), forces compared clipped to 1.5 throttle, B3's objective as the image anchor" \
  > runs/c2/eval.log 2>&1
