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
# the oracle loops at the row's own resolution (64 px: the runs every earlier row shares)
size = jp.load_synthesizer(ckpt).config.size
tag, at = ("", None) if size == 64 else (f"_{size}px", size)
oracle = {
    sc: ab._fig9(out / f"oracle_fig9_{sc}{tag}", sc, ("oracle",), None, True, at)
    for sc in ab.SCENARIOS
}
row = ab.evaluate_row(name, ckpt, out, oracle, quick=False, progress=True)
rows = json.loads((out / "ablation.json").read_text())
rows = [r for r in rows if r["name"] != name] + [{**row, "minutes": minutes, "note": note}]
ab._write(out, rows)
print(ab.markdown(rows))
