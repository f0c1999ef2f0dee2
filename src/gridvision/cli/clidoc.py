"""Generate ``docs/cli.md``, the command-line reference, from the argument parser itself:
``python -m gridvision.cli.clidoc [OUT]`` (default ``docs/cli.md``).

Every command and sub-command of :func:`gridvision.cli.build_parser` is listed in the order
``gridvision --help`` gives them, each with its one-line summary and its whole ``--help`` text
(options, units, defaults, exit statuses) as argparse formats it at a fixed width of
:data:`WIDTH` columns, so the page does not depend on the terminal it was made in.  A test
(``tests/cli/test_clidoc.py``) checks that the committed page equals this output.
"""

from __future__ import annotations

import argparse
import os
import sys
from contextlib import contextmanager
from pathlib import Path

#: the column width the help texts are formatted at (argparse reads it from ``COLUMNS``)
WIDTH = 100

HEADER = """# Command-line reference

Generated from the argument parser by `python -m gridvision.cli.clidoc` (do not edit by hand:
`tests/cli/test_clidoc.py` compares this page with the generator's output). Each section is what
`gridvision COMMAND --help` prints.
"""


@contextmanager
def _columns(width: int):
    """argparse's help formatter takes its width from ``COLUMNS``; pin it while formatting."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width)
    try:
        yield
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, str, argparse.ArgumentParser]]:
    """(name, one-line help, parser) of each sub-command of ``parser``, in registration order."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: (a.help or "") for a in action._choices_actions}
            for name, sub in action.choices.items():
                out.append((name, helps.get(name, ""), sub))
    return out


def _walk(parser: argparse.ArgumentParser, path: list[str]):
    """Depth first: (command words, one-line help, parser) of every command under ``parser``."""
    for name, summary, sub in _subcommands(parser):
        yield path + [name], summary, sub
        yield from _walk(sub, path + [name])


def _fence(text: str) -> str:
    return "```text\n" + text.rstrip("\n") + "\n```\n"


def render() -> str:
    """The whole of ``docs/cli.md`` as text."""
    from . import build_parser

    with _columns(WIDTH):
        top = build_parser()
        parts = [HEADER, "## gridvision\n", _fence(top.format_help())]
        commands = list(_walk(top, ["gridvision"]))
        parts.insert(
            1,
            "Commands: "
            + ", ".join(f"[`{' '.join(words[1:])}`](#{'-'.join(words)})" for words, _, _ in commands)
            + ".\n",
        )
        for words, summary, sub in commands:
            anchor = "-".join(words)
            parts.append(f"## {' '.join(words)} {{#{anchor}}}\n")
            if summary:
                parts.append(summary.replace("<", "&lt;").strip() + "\n")
            parts.append(_fence(sub.format_help()))
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    """``python -m gridvision.cli.clidoc [OUT]``: write :func:`render` to OUT (default
    ``docs/cli.md``); returns the exit status."""
    p = argparse.ArgumentParser(
        prog="python -m gridvision.cli.clidoc",
        description="write the command-line reference (Markdown) generated from argparse",
    )
    p.add_argument("out", nargs="?", default="docs/cli.md", help="output file (default docs/cli.md)")
    args = p.parse_args(argv)
    Path(args.out).write_text(render())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
