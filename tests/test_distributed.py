"""A sweep split over two processes on JAX's distributed runtime (localhost coordinator, CPU
devices, gloo collectives) equals the single-process sweep exactly."""

import json
import socket
import subprocess
import sys

import pytest

SWEEP = ["-m", "jaxpix.cli", "sweep", "--width", "8", "--height", "8", "--duration", "0.5",
         "--fps", "10", "--grid", "3x3", "--x2-range", "-4", "4", "--x3-range", "-2", "2",
         "--sbar", "10", "--chunk", "2"]  # fmt: skip


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_sweep_over_two_processes_equals_the_single_process_sweep(tmp_path):
    port = _free_port()
    two = tmp_path / "two"
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                *SWEEP,
                "-o",
                str(two),
                "--coordinator",
                f"127.0.0.1:{port}",
                "--processes",
                "2",
                "--process-id",
                str(i),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for i in (0, 1)
    ]
    one = subprocess.run([sys.executable, *SWEEP, "-o", str(tmp_path / "one")],
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    outs = [p.communicate(timeout=600) for p in procs]
    assert one.returncode == 0, one.stderr
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    single = json.loads((tmp_path / "one" / "sweep.json").read_text())
    merged = json.loads((two / "sweep.json").read_text())
    assert merged["aggregate"]["processes"] == 2 and merged["aggregate"]["devices"] == 2
    assert single["aggregate"]["processes"] == 1
    assert merged["runs"] == single["runs"]  # every summary of all 9 runs, bit for bit
    assert merged["initial_states"] == single["initial_states"]
    assert "wrote" in outs[0][0] and "wrote" not in outs[1][0]  # process 0 writes


def test_bad_distributed_flags_are_one_line(tmp_path, capsys):
    from jaxpix.cli import main

    for args, words in [
        (["--coordinator", "127.0.0.1:1"], "needs --coordinator, --processes and --process-id"),
        (["--coordinator", "127.0.0.1:1", "--processes", "2", "--process-id", "2"],
         "process id must be in 0..1 for 2 processes"),
        (["--coordinator", "nohost"], "argument --coordinator: must be host:port"),
    ]:  # fmt: skip
        assert main(["sweep", *args, "-o", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and "\n" not in err, err
