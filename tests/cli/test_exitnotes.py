"""Each command's --help says what its own exit statuses mean (issue 21): a note on every
command, 3 named exactly where the command's code can return it, and the note printed."""

import argparse
import inspect

import pytest

from gridvision import cli
from gridvision.cli.exitnotes import NOTES, _walk
from gridvision.tools import demo


def _leaves():
    out = {}
    for path, p in _walk(cli.build_parser(), ()):
        func = p.get_default("func")
        if path and func is not None:
            out[path] = (p, func)
    return out


def _returns_3(func) -> bool:
    """Whether the handler's code (and the library call it hands its status to) can return 3:
    read from the source, independently of the notes."""
    src = inspect.getsource(func)
    if "demo.run(" in src:
        src += inspect.getsource(demo.run)
    return "EXIT_TOO_FEW_OK" in src or "else 3" in src or "return 3" in src


def test_every_command_has_its_own_note():
    leaves = _leaves()
    assert len(leaves) >= 15
    assert set(leaves) <= set(NOTES), sorted(set(leaves) - set(NOTES))
    for path, (p, func) in leaves.items():
        note = p.epilog
        assert note == NOTES[path] and note.startswith("exit status: 0 ")
        assert "; 2 bad input" in note and "130 interrupted" in note, path
        assert ("; 3 " in note) == _returns_3(func), (path, note)
    assert leaves[("recover",)][0].epilog != leaves[("compare",)][0].epilog
    assert "--min-ok" in leaves[("recover",)][0].epilog and "--min-ok" not in leaves[("calibrate",)][0].epilog


@pytest.mark.parametrize("argv", [["recover", "--help"], ["motor", "allocate", "--help"], ["render", "--help"]])
def test_the_note_is_printed_with_help(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    p = cli.build_parser()
    for name in argv[:-1]:
        p = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
    assert " ".join(p.epilog.split()) in out
