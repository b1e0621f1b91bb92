"""What `pip install .` puts in site-packages, the version, names that moved, and the
synthesizer cache after a retrain."""

import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpix as jp
from jaxpix import cli
from jaxpix.checkpoints import save_checkpoint
from jaxpix.synthesizer import FlowNet

ROOT = Path(__file__).resolve().parents[1]


def test_the_wheel_holds_one_package_and_its_workflows(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(tmp_path)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    (wheel,) = tmp_path.glob("jaxpix-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"jaxpix", f"jaxpix-{jp.__version__}.dist-info"}, tops
    info = f"jaxpix-{jp.__version__}.dist-info/top_level.txt"
    assert zipfile.ZipFile(wheel).read(info).decode().split() == ["jaxpix"]
    for module in ("jaxpix/train/finetune.py", "jaxpix/analysis/fig9.py", "jaxpix/cli.py"):
        assert module in names
    assert any(n.startswith("jaxpix/assets/synth-default/") for n in names)
    assert any(n.endswith("/jaxpix-checksums.json") for n in names)  # the shipped one is sealed
    assert not any("benchmarks" in n for n in names)


def test_version_comes_from_the_installed_metadata(capsys):
    assert jp.__version__ == metadata.version("jaxpix")
    with pytest.raises(SystemExit) as info:
        cli.build_parser().parse_args(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"jaxpix {jp.__version__}"


def test_moved_names_say_where_they_went():
    with pytest.raises(AttributeError, match="jaxpix.renderer.leader_coverage"):
        jp.leader_coverage  # noqa: B018
    with pytest.raises(AttributeError, match="no attribute 'nonsense'"):
        jp.nonsense  # noqa: B018
    from jaxpix.control import LearnedReference, OracleReference, Scene

    assert Scene is jp.Scene and OracleReference is jp.OracleReference
    assert LearnedReference is jp.LearnedReference


def test_a_retrained_checkpoint_is_not_served_from_the_cache(tmp_path):
    cfg = jp.SynthConfig(size=16, width_mult=0.25, name="tiny")
    meta = {"size": 16, "width_mult": 0.25, "name": "tiny", "kind": "params"}
    x = jnp.zeros((1, 16, 16, 3))
    first = FlowNet(cfg, zero_head=False).init(jax.random.key(0), x, jnp.zeros((1,)))
    save_checkpoint(tmp_path, 1, first, meta)
    a = jp.load_synthesizer(tmp_path)
    assert jp.load_synthesizer(tmp_path) is a  # cached while the files are unchanged
    second = FlowNet(cfg, zero_head=False).init(jax.random.key(1), x, jnp.zeros((1,)))
    save_checkpoint(tmp_path, 2, second, meta)  # a retrain into the same directory
    b = jp.load_synthesizer(tmp_path)
    assert jp.checkpoint_info(tmp_path)["step"] == 2
    leaves_b, leaves_2 = jax.tree.leaves(b.params), jax.tree.leaves(second)
    for p, q in zip(leaves_b, leaves_2, strict=True):
        np.testing.assert_array_equal(np.asarray(p), np.asarray(q))


def test_moved_module_names_say_where_they_went():
    from jaxpix import closedloop, control, renderer, synthesizer

    for module, name, where in ((synthesizer, "conv2d", "jaxpix.layers.conv2d"),
                                (control, "CONTROLLERS", "ErrorKind"),
                                (closedloop, "MODES", "Mode"),
                                (renderer, "composite", "removed")):  # fmt: skip
        with pytest.raises(AttributeError, match=where):
            getattr(module, name)


def test_an_option_given_as_text_is_checked_not_guessed():
    y, ybar, y0 = (jnp.full((2, 2, 3), v) for v in (0.2, 0.5, 0.1))
    np.testing.assert_allclose(jp.error_image("plain", ybar, y, y0), ybar - y)
    np.testing.assert_allclose(
        jp.error_image("generalized", ybar, y, y0), jnp.abs(y - y0) - jnp.abs(ybar - y0)
    )
    for make, text in ((lambda: jp.error_image("plane", ybar, y, y0), "error image"),
                       (lambda: jp.PixelController(kind="plane"), "controller"),
                       (lambda: jp.SimConfig(mode="sample"), "mode"),
                       (lambda: jp.LearnedReference(None, background="rendered"), "background"),
                       (lambda: jp.initial_gain("scaler", jp.Camera()), "gain parametrization"),
                       (lambda: jp.make_reference("exact"), "reference")):  # fmt: skip
        with pytest.raises(jp.JaxpixError, match=f"unknown {text}"):
            make()
