"""Every numeric and enumerated flag of every subcommand, at its boundaries, through the CLI in
this process: exit status 2, one line on stderr naming the flag, no traceback, nothing written.

The flags come from the parser itself, so a flag added later is covered (and one added without
a checked type fails ``test_every_flag_has_a_checked_type``). The bad values are generated from
each flag's declared range: the fixed boundary set (0, negative, NaN, inf, empty, huge, wrong
type) and, with hypothesis, values drawn outside the range.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxpix import cli
from jaxpix.camera import MAX_SIDE

FIXED = ("0", "-1", "nan", "inf", "-inf", "", " ", "1e400", "1e30", "-1e30", "abc", "1.5", "0x10",
         "1" * 400)  # fmt: skip
CHECKED = (cli._Number, cli._List, cli._Names)


def _flags() -> list[tuple[str, argparse.Action]]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    out = []
    for name, p in sub.choices.items():
        for a in p._actions:
            if a.option_strings and a.dest not in ("help", "output") and a.nargs != 0:
                out.append((name, a))
    return out


FLAGS = _flags()
CHECKABLE = [(c, a) for c, a in FLAGS if isinstance(a.type, CHECKED) or a.choices
             or a.type in (cli._grid, cli._address)]  # fmt: skip


def _bad(action: argparse.Action, text: str) -> bool:
    """Whether ``text`` is outside what the flag accepts (by the flag's own declaration)."""
    t = action.type
    if action.choices:
        v = t(text) if callable(t) else text
        return v not in action.choices
    try:
        t(text)
    except argparse.ArgumentTypeError:
        return True
    return False


def _run(command: str, action: argparse.Action, text: str) -> None:
    """The case: ``jaxpix COMMAND FLAG TEXT -o DIR`` in an empty directory."""
    flag = action.option_strings[-1]
    if isinstance(action.nargs, int):  # each value on its own: the type sees every one
        args = [flag, *[text] * action.nargs]
    else:  # FLAG=VALUE, so that a value starting with "-" is not read as an option
        args = [f"{flag}={text}"]
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        os.chdir(tmp)
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                rc = cli.main([command, *args, "-o", str(Path(tmp) / "out")])
        finally:
            os.chdir(cwd)
        left = os.listdir(tmp)
    msg = err.getvalue().strip()
    case = f"jaxpix {command} {action.option_strings[-1]} {text!r}"
    assert rc == 2, case
    assert msg and "\n" not in msg and "Traceback" not in msg, (case, msg)
    assert any(o in msg for o in action.option_strings), (case, msg)
    if not text.lstrip().startswith("-"):  # argparse reads "-inf" alone as an option
        assert "expected" not in msg, (case, msg)  # refused by the flag's own check
    assert left == [], (case, left)


def test_every_flag_has_a_checked_type():
    """No numeric or enumerated flag escapes: each is a range, a list, a set of names or a
    choice. The only free-text flags are paths and the leader-profile spec (its own parser)."""
    free = {"checkpoint", "gain_file", "json", "sheet", "leader_profile"}
    for command, a in FLAGS:
        assert (command, a) in CHECKABLE or a.dest in free, (command, a.option_strings)
    assert len(CHECKABLE) > 80


@pytest.mark.parametrize("command, action", CHECKABLE,
                         ids=[f"{c}{a.option_strings[-1]}" for c, a in CHECKABLE])  # fmt: skip
def test_boundary_values_are_refused_in_one_line(command, action):
    cases = [v for v in (*FIXED, "bogus", "NONE", "1x", "0x5", "5x0", "1e9x2") if _bad(action, v)]
    assert len(cases) >= 5, (command, action.option_strings)
    for text in cases:
        _run(command, action, text)


def _outside(action: argparse.Action):
    t = action.type
    if isinstance(t, cli._Number):
        floats = st.floats(allow_nan=True, allow_infinity=True).map(repr)
        ints = st.integers(min_value=-(10**12), max_value=10**12).map(str)
        return st.one_of(floats, ints).filter(lambda s: _bad(action, s))
    return st.text(max_size=12).filter(lambda s: "\x00" not in s and _bad(action, s))


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_generated_bad_values_are_refused_in_one_line(data):
    command, action = data.draw(st.sampled_from(CHECKABLE), label="flag")
    text = data.draw(_outside(action), label="value")
    _run(command, action, text)


def test_the_ranges_admit_the_defaults():
    """Every default passes its own flag's check (a range that refused its default would make
    the flag unusable, and the test above would still pass)."""
    for command, a in CHECKABLE:
        if a.default is None or isinstance(a.default, list | tuple) and a.nargs == 2:
            continue
        text = (",".join(map(str, a.default)) if isinstance(a.default, list)
                else "x".join(map(str, a.default)) if isinstance(a.default, tuple)
                else str(a.default))  # fmt: skip
        assert not _bad(a, text), (command, a.option_strings, text)


def test_an_image_too_large_to_render_is_refused_by_the_api_too():
    import jaxpix as jp

    for side in (MAX_SIDE + 1, 100_000):
        with pytest.raises(jp.JaxpixError, match=f"at most {MAX_SIDE} pixels") as info:
            jp.Camera(width=side, height=64)
        assert "\n" not in str(info.value)
    assert jp.Camera(width=MAX_SIDE, height=8).width == MAX_SIDE
