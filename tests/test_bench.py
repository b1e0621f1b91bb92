"""`jaxpix bench --quick` runs every comparison end to end (no timing assertions: the numbers
of a smoke run mean nothing)."""

import json
import math

import pytest

from jaxpix import cli


@pytest.mark.slow
def test_bench_quick_writes_the_table(tmp_path, capsys):
    assert cli.main(["bench", "--quick", "-o", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "bench.json").read_text())
    rows = {c["comparison"]: c for c in report["comparisons"]}
    for key in (
        "renderer share",
        "render inside the loop",
        "per-trajectory Python loop",
        "gradient vs forward",
        "tuning step vs its forward",
        "sweep",
    ):
        assert any(key in name for name in rows), key
    timed = [c for c in rows.values() if "skipped" not in c]
    assert all(math.isfinite(c["ratio"]) and c["ratio"] > 0 and c["peer"] for c in timed)
    # the Python peer does the same work: its states equal the vmapped loop's
    (py,) = [c for n, c in rows.items() if "Python loop" in n]
    assert py["max_state_difference"] < 1e-3
    parts = report["profile"]["parts"]
    assert len(parts) == 6 and all(p["s"] > 0 for p in parts[:-1])
    text = (tmp_path / "BENCHMARKS.md").read_text()
    assert "| comparison |" in text and "Where a closed-loop frame goes" in text
    assert "target(s) missed" in capsys.readouterr().out
    try:
        import torch  # noqa: F401
    except ImportError:  # CI's install has no PyTorch: the layer profile is left out
        assert report["layers"] is None
    else:
        layers = [x["layer"] for x in report["layers"]["layers"]]
        assert layers[0] == "enc0" and layers[-2:] == ["head", "sampler"]
        assert all(x["jaxpix_fwd_s"] > 0 and x["torch_fwd_bwd_s"] > 0
                   for x in report["layers"]["layers"])  # fmt: skip
        assert "layer by layer against PyTorch" in text
