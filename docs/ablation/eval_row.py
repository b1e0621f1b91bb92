"""Score one more ablation row into runs/abl/eval, keeping the rows already there:

python docs/ablation/eval_row.py NAME CHECKPOINT MINUTES NOTE
"""

import json
import sys
from pathlib import Path

import jaxpix as jp
from jaxpix.analysis import ablation as ab

name, ckpt, minutes, note = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
out = Path("runs/abl/eval")
# the oracle loops at the row's own resolution
oracle = ab.oracle_loops(out, jp.checkpoint_info(ckpt)["size"])
row = ab.evaluate_row(name, ckpt, out, oracle, quick=False, progress=True)
rows = json.loads((out / "ablation.json").read_text())
rows = [r for r in rows if r["name"] != name] + [{**row, "minutes": minutes, "note": note}]
ab._write(out, rows)
print(ab.markdown(rows))
