"""Issue 13's ablation: synthesizers trained with different objectives, judged in images, in
control space and in the closed loop.

For each row (a name, a checkpoint, how it was trained and how long it took):

* image quality: mean L1 and PSNR of ŷ̄ against the true view (``analysis.openloop``'s cases,
  s̄ in {10, 15, 20, 25, 30} m, s from 5.5 to 40 m);
* control space (``analysis.openloop.control_report``, s from 4 to 80 m): max and RMS |u - u*|
  (N) over the held-out streets, the worst equilibrium errors with and without feedforward,
  sign failures, ε2 at s̄ = 10 m over the analysed region;
* the learned Fig. 9 (``analysis.fig9``, generalized error, both scenarios, its four cases):
  the worst 95th percentile of |s_learned(t) - s_oracle(t)| at s̄ = 10 and 20 m, collisions.

    python -m jaxpix.analysis.ablation -o docs/ablation NAME=DIR[:MINUTES[:NOTE]] ...

writes ``ablation.json``, ``ablation.md`` and, per row, ``ROW/control.md`` and its figures. The
oracle loops are run once and shared by every row.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np

import jaxpix as jp
from jaxpix.analysis import fig9, openloop
from jaxpix.files import atomic_write, json_ready, write_json

SCENARIOS = ("seed", "road")


def _fig9_source(references, checkpoint, size=None) -> dict:
    """What a set of Fig. 9 runs was computed from: cached runs are reused only for an equal
    record (the references, the resolution, and the learned model's path, step, data and the
    fingerprint of its parameters)."""
    source = {"references": list(references), "checkpoint": None}
    if size is not None:  # left out at the default, so earlier runs' records still match
        source["size"] = size
    if "learned" in references:
        info = jp.checkpoint_info(checkpoint)
        # the fingerprint too: another model exported into the same directory at the same
        # step must not reuse this one's runs
        source["checkpoint"] = {"path": str(checkpoint or "shipped"), "step": info["step"],
                                "data": info.get("data"),
                                "fingerprint": fingerprint(checkpoint)}  # fmt: skip
    return json_ready(source)


def _fig9(out: Path, scenario: str, references, checkpoint, progress, size=None) -> dict:
    """The Fig. 9 runs of one reference (generalized error); reused from ``out`` when it holds
    them already for the same checkpoint (an interrupted ablation resumes). ``size``: the
    camera's pixels a side (default: the synthesizer's, 64 px for the oracle alone)."""
    source = _fig9_source(references, checkpoint, size)
    src = out / "source.json"
    cached = src.exists() and json.loads(src.read_text()) == source
    if cached and (out / "fig9.json").exists() and (out / "fig9_spacing.npz").exists():
        rows = json.loads((out / "fig9.json").read_text())
    else:
        rows = fig9.run(
            out,
            scenario=fig9.SCENARIOS[scenario],
            references=references,
            controllers=("generalized",),
            checkpoint=checkpoint,
            size=size,
            progress=progress,
        )
        write_json(src, source, indent=None)
    return {"rows": rows, "spacing": np.load(out / "fig9_spacing.npz")["spacing"]}


def oracle_loops(out: Path, size: int, progress=True) -> dict:
    """The oracle's Fig. 9 runs at ``size`` px a side, shared by every row of that resolution
    (at 64 px in the directories every earlier row used)."""
    tag, at = ("", None) if size == 64 else (f"_{size}px", size)
    return {
        sc: _fig9(out / f"oracle_fig9_{sc}{tag}", sc, ("oracle",), None, progress, at)
        for sc in SCENARIOS
    }


def _case(row) -> tuple:
    return row["street"], row["colour"], float(row["sbar_m"])


def loop_columns(learned: dict, oracle: dict) -> dict:
    """Worst p95 |s_learned - s_oracle| (m) per s̄, per case, and collisions. The two sets of
    runs must be the same cases in the same order, on the same frame times."""
    cases = [_case(r) for r in learned["rows"]]
    if cases != [_case(r) for r in oracle["rows"]] or (
        np.shape(learned["spacing"]) != np.shape(oracle["spacing"])
    ):
        raise jp.JaxpixError(
            "the learned and oracle Fig. 9 runs are not the same cases and frames; delete the "
            "stale run directories (fig9_* and oracle_fig9_*) and score the row again"
        )
    out = {}
    for sbar in (10.0, 20.0):
        idx = [i for i, r in enumerate(learned["rows"]) if r["sbar_m"] == sbar]
        p95 = [
            float(np.percentile(np.abs(learned["spacing"][i] - oracle["spacing"][i]), 95))
            for i in idx
        ]
        out[f"p95_vs_oracle_{sbar:g}_m"] = openloop.worst(p95)  # a run off the floats: inf
        out[f"p95_vs_oracle_{sbar:g}_by_case_m"] = p95
    out["collisions"] = sum(r["collided"] for r in learned["rows"])
    # a NaN spacing is never below s_min: such a run is no collision, and no evidence
    out["non_finite_runs"] = sum(not r.get("finite", True) for r in learned["rows"])
    return out


def _undefined_as_label(v: float):
    return "oracle: none" if np.isnan(v) else v


def fingerprint(checkpoint) -> str:
    """SHA-256 over the checkpoint's sealed checksum files (its parameters' contents, by
    proxy): a different model exported into the same directory at the same step differs."""
    from jaxpix.pretrained import DEFAULT_CHECKPOINT

    root = Path(DEFAULT_CHECKPOINT if checkpoint is None else checkpoint)
    h = hashlib.sha256()
    for f in sorted(root.rglob("jaxpix-checksums.json")):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def evaluate_row(name: str, checkpoint, out: Path, oracle: dict, *, quick=False, progress=True):
    synth = jp.load_synthesizer(checkpoint)
    row_dir = out / name
    row_dir.mkdir(parents=True, exist_ok=True)
    img_rows, _ = openloop.evaluate(
        synth,
        cases=openloop.default_cases(quick),
        s_grid=np.arange(5.5, 40.0 + 1e-9, 2.0 if quick else 1.0),
        progress=progress,
    )
    control = openloop.control_report(synth, row_dir, quick=quick, progress=progress)
    res = {
        "name": name,
        "checkpoint": str(checkpoint) if checkpoint else "shipped",
        "step": jp.checkpoint_info(checkpoint)["step"],
        "fingerprint": fingerprint(checkpoint),
        "quick": bool(quick),
        "l1": float(np.mean([r["l1"] for r in img_rows])),
        "psnr_db": float(np.mean([r["psnr_db"] for r in img_rows])),
        **control_columns(control),
    }
    for sc in SCENARIOS:
        learned = _fig9(row_dir / f"fig9_{sc}", sc, ("learned",), checkpoint, progress)
        res[sc] = loop_columns(learned, oracle[sc])
    return res


def control_columns(control: dict) -> dict:
    """A row's control-curve columns from ``openloop.control_report``'s result: the held-out
    streets' (red and blue) and the held-out street-and-colour cases', generalized error."""
    held = [
        r for r in control["rows"] if r["split"] == "held-out street" and r["kind"] == "generalized"
    ]
    held_col = [
        r
        for r in control["rows"]
        if r["split"] == "held-out street and colour" and r["kind"] == "generalized"
    ]
    worst = lambda sel, k: openloop.worst(r[k] for r in sel)  # noqa: E731
    return {
        "max_du_heldout_N": worst(held, "max_du_N"),
        "max_du_saturated_heldout_N": worst(held, "max_du_saturated_N"),
        "rms_du_heldout_N": float(np.sqrt(np.mean([r["rms_du_N"] ** 2 for r in held]))),
        "eq_ff_worst_heldout": worst(held, "eq_ff_rel_error"),
        # JSON keeps inf and NaN both as null: an undefined target is stored as its label
        "eq_noff_worst_heldout": _undefined_as_label(openloop.worst_noff(held)),
        "eq_ff_worst_heldout_colour": worst(held_col, "eq_ff_rel_error"),
        "eq_noff_worst_heldout_colour": _undefined_as_label(openloop.worst_noff(held_col)),
        "wrong_sign_cases": sum(
            not r["sign_ok_where_oracle"] for r in control["rows"] if r["kind"] == "generalized"
        ),
        "eps2_s10_N": control["eps2_s10_N"],
        "targets": control["targets"],
    }


COLUMNS = (
    ("name", "row"),
    ("minutes", "training (min)"),
    ("l1", "L1"),
    ("psnr_db", "PSNR (dB)"),
    ("max_du_saturated_heldout_N", "max abs(u - u*), saturated (N)"),
    ("rms_du_heldout_N", "RMS abs(u - u*) (N)"),
    ("eq_ff_worst_heldout", "eq. error with ff"),
    ("eq_noff_worst_heldout", "without ff"),
    ("eq_ff_worst_heldout_colour", "with ff, held-out colour"),
    ("eq_noff_worst_heldout_colour", "without ff, held-out colour"),
    ("wrong_sign_cases", "wrong-sign cases"),
    ("eps2_s10_N", "ε2 at s̄ = 10 (N)"),
    ("seed.p95_vs_oracle_10_m", "Fig. 9 seed, p95 vs oracle, s̄ = 10 (m)"),
    ("seed.p95_vs_oracle_20_m", "s̄ = 20 (m)"),
    ("road.p95_vs_oracle_10_m", "Fig. 9 road, s̄ = 10 (m)"),
    ("road.p95_vs_oracle_20_m", "s̄ = 20 (m)"),
    ("collisions", "collisions"),
)


def _get(row, key):
    if key == "collisions":
        n = sum(row[sc]["collisions"] for sc in SCENARIOS)
        off = sum(row[sc].get("non_finite_runs", 0) for sc in SCENARIOS)
        return f"{n}, and {off} runs off the floats" if off else n
    v = row
    for part in key.split("."):
        v = v.get(part) if isinstance(v, dict) else None
    return v


def markdown(rows) -> str:
    def fmt(key, v):
        if v is None:  # JSON keeps a missing root (inf) as null
            return "no root" if key.startswith("eq_") else "–"
        if isinstance(v, str):
            return v
        if key.startswith("eq_"):
            return "no root" if not np.isfinite(v) else f"{100 * v:.1f} %"
        if key == "l1":
            return f"{v:.4f}"
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"

    lines = ["| " + " | ".join(h for _, h in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(fmt(k, _get(r, k)) for k, _ in COLUMNS) + " |" for r in rows]
    notes = [f"- **{r['name']}**: {r['note']}" for r in rows if r.get("note")]
    return "\n".join(lines + [""] + notes) + "\n"


def run(out_dir, specs, *, quick: bool = False, progress: bool = True) -> list[dict]:
    out = Path(out_dir)
    for _, checkpoint, _, _ in specs:  # every row's checkpoint loads before anything is written
        jp.checkpoint_info(checkpoint)
    out.mkdir(parents=True, exist_ok=True)
    oracles = {}  # per image size, run when a row first needs it
    done = {}
    if (out / "ablation.json").exists():  # rows of an earlier invocation are kept
        done = {r["name"]: r for r in json.loads((out / "ablation.json").read_text())}
    rows = []
    for name, checkpoint, minutes, note in specs:
        # a row is reused only when scored from the same checkpoint (path, step and contents)
        # at the same fidelity; rows scored before a field was recorded match without it
        prev = done.get(name)
        step, fp = jp.checkpoint_info(checkpoint)["step"], fingerprint(checkpoint)
        if (
            prev is not None
            and prev["checkpoint"] == (str(checkpoint) if checkpoint else "shipped")
            and prev.get("quick", False) == quick
            and prev.get("step", step) == step
            and prev.get("fingerprint", fp) == fp
        ):
            rows.append({**prev, "minutes": minutes, "note": note})
            continue
        size = jp.checkpoint_info(checkpoint)["size"]
        if size not in oracles:
            oracles[size] = oracle_loops(out, size, progress)
        row = evaluate_row(name, checkpoint, out, oracles[size], quick=quick, progress=progress)
        rows.append({**row, "minutes": minutes, "note": note})
        _write(out, rows + _kept(done, rows))  # an interrupted run loses no row
    _write(out, rows + _kept(done, rows))
    return rows


def _kept(done: dict, rows) -> list[dict]:
    """The earlier invocations' rows that this one did not score again (kept in the files)."""
    names = {r["name"] for r in rows}
    return [r for r in done.values() if r["name"] not in names]


def _write(out: Path, rows) -> None:
    text = json.dumps(json_ready(rows), indent=1)
    atomic_write(out / "ablation.json", lambda t: Path(t).write_text(text))
    atomic_write(out / "ablation.md", lambda t: Path(t).write_text(markdown(rows)))


def parse_spec(spec: str):
    """NAME=DIR[:MINUTES[:NOTE]]; DIR "shipped" is the packaged checkpoint."""
    if "=" not in spec:
        raise jp.JaxpixError(f"row {spec!r} is not NAME=DIR[:MINUTES[:NOTE]]")
    name, rest = spec.split("=", 1)
    parts = rest.split(":", 2)
    if not name or not parts[0]:
        raise jp.JaxpixError(f"row {spec!r} needs a NAME and a DIR: NAME=DIR[:MINUTES[:NOTE]]")
    ckpt = None if parts[0] == "shipped" else parts[0]
    try:
        minutes = float(parts[1]) if len(parts) > 1 and parts[1] else None
    except ValueError:
        raise jp.JaxpixError(f"row {spec!r}: MINUTES must be a number, got {parts[1]!r}") from None
    return name, ckpt, minutes, parts[2] if len(parts) > 2 else ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="ablation")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("rows", nargs="+", help="NAME=DIR[:MINUTES[:NOTE]]")
    args = ap.parse_args()
    try:
        rows = run(args.output, [parse_spec(s) for s in args.rows], quick=args.quick)
    except jp.JaxpixError as err:
        ap.exit(2, f"error: {err}\n")
    print(markdown(rows))


if __name__ == "__main__":
    from jaxpix.cli import module_entry

    module_entry(main, "python -m jaxpix.analysis.ablation")
