"""The exit-status note of each command's ``--help`` (issue 21: one note for every command said
"3 (recover) ..." where exit 3 means something else, or nothing).  :func:`apply` sets them on
the parser :func:`gridvision.cli.build_parser` builds; ``tests/cli/test_exitnotes.py`` holds each
note to the statuses its command returns."""

from __future__ import annotations

import argparse

__all__ = ["NOTES", "apply"]

_BAD = "2 bad input or a refused request (one line on stderr names the file, row or key; nothing is replaced)"
_INT = "130 interrupted (Ctrl-C: nothing partial is left)"


def _note(*middle: str, done: str = "0 done") -> str:
    return "exit status: " + "; ".join((done, _BAD, *middle, _INT))


#: command path (subcommand names) -> its note; () is the program's own
NOTES: dict[tuple[str, ...], str] = {
    (): _note(
        "3 the command's own 'not enough' outcome (recover: too few frames ok; compare: no pose "
        "compared; motor allocate: no currents; motor simulate: no encoder frame ok; sweep: some points "
        "failed): see each command's --help"
    ),
    ("render",): _note(done="0 the dataset was written"),
    ("recover",): _note(
        "3 recover ran, but fewer frames were ok than --min-ok asks (default: none was ok); the "
        "poses CSV is written, see its reason column"
    ),
    ("inspect",): _note(done="0 the overlays were written"),
    ("calibrate",): _note(done="0 the calibrated rig (and report) were written"),
    ("bench",): _note(done="0 the benchmark ran and its report was written"),
    ("sweep",): _note(
        "3 some points failed (rerun to retry them: finished points are kept and not run again)",
        done="0 every point finished (done or invalid)",
    ).replace(_INT, "130 interrupted (finished points are kept)"),
    ("live",): _note(
        "3 the run ended by itself (its sources ended, --duration) and no frame set came back ok",
        done="0 done, or stopped by SIGINT/SIGTERM (files complete, summary printed)",
    ),
    ("compare",): _note("3 no pose could be compared (no orientation, or none within the truth's time span)"),
    ("incremental", "simulate"): _note(done="0 the counts were written"),
    ("incremental", "recover"): _note(done="0 the orientations were written"),
    ("incremental", "paper"): _note(),
    ("motor", "export"): _note(done="0 the model was written"),
    ("motor", "allocate"): _note("3 no currents make this torque (the JSON says why)", done="0 currents found"),
    ("motor", "simulate"): _note(
        "3 the encoder was in the loop and none of its frames was ok (the outputs are written)"
    ),
    ("pattern", "export"): _note(done="0 the pattern was written"),
    ("demo",): _note("3 the demo ran, but none of its frames came back ok"),
    ("warmup",): _note(done="0 the kernels are compiled"),
}


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, (*path, name))


def apply(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Set the note of every command of ``parser`` that has one (a command group's own parser,
    e.g. ``gridvision motor``, keeps none)."""
    for path, p in _walk(parser, ()):
        if path in NOTES:
            p.epilog = NOTES[path]
    return parser
