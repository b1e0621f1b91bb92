"""Issue 13, session 34: is the learned control error variance or bias? The control curves
of an *output* ensemble (every member's view averaged, ŷ̄ and the background ŷ0 alike)
against its members, each scored as the ablation scores a row (held-out streets, red and
blue, generalized error; `analysis.ablation.control_columns`). If averaging members trained
on different streams of the same objective cut the force error, the error is the stream's
noise (more data or members would help); if not, it is the objective's bias.

python docs/ablation/E-ensemble/ensemble.py OUT CHECKPOINT...   (the first is the baseline)
"""

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

import jaxpix as jp
from jaxpix import quality
from jaxpix.analysis import ablation, openloop


@struct.dataclass
class OutputEnsemble(jp.Synthesizer):
    """The mean of its members' views (the first member's config and parameters stand in for
    the network; only ``batch_and_flow`` is used by the control curves)."""

    members: tuple = ()

    def batch_and_flow(self, images, sbar):
        outs = [m.batch_and_flow(images, sbar) for m in self.members]
        mean = lambda xs: jnp.mean(jnp.stack(xs), axis=0)  # noqa: E731
        return mean([v for v, _ in outs]), mean([f for _, f in outs])


def main() -> None:
    out, ckpts = Path(sys.argv[1]), sys.argv[2:]
    synths = [jp.load_synthesizer(c) for c in ckpts]
    ens = OutputEnsemble(synths[0].config, synths[0].params, members=tuple(synths))
    rows = []
    for name, synth in [*zip(ckpts, synths, strict=True), ("ensemble", ens)]:
        t0 = time.perf_counter()
        d = out / Path(name).name
        d.mkdir(parents=True, exist_ok=True)
        control = openloop.control_report(synth, d, progress=False)
        cols = ablation.control_columns(control)
        cols.pop("targets")
        rows.append({"name": name, **cols, "seconds": round(time.perf_counter() - t0, 1)})
        print(json.dumps(rows[-1]), flush=True)
    # how far apart the members are, against how far each is from the exact control: the
    # generalized u(s) on the held-out streets, every s̄, s in [4, 80] m
    cases = [c for c in openloop.control_cases() if c.split == "held-out street"]
    hats = {
        name: np.asarray(quality.control_curves(synth, cases, openloop.SBARS).hat["generalized"])
        for name, synth in [*zip(ckpts, synths, strict=True), ("ensemble", ens)]
    }
    star = np.asarray(quality.control_curves(synths[0], cases, openloop.SBARS).star["generalized"])
    rms = lambda a: float(np.sqrt(np.mean(a**2)))  # noqa: E731
    spread = {
        "rms_du_N": {k: rms(h - star) for k, h in hats.items()},
        "rms_between_members_N": {
            f"{a} - {b}": rms(hats[a] - hats[b])
            for i, a in enumerate(ckpts)
            for b in ckpts[i + 1 :]
        },
    }
    print(json.dumps(spread), flush=True)
    (out / "ensemble.json").write_text(json.dumps({"rows": rows, "spread": spread}, indent=1))
    print(jax.devices()[0].platform)


if __name__ == "__main__":
    main()
