"""``gridvision`` command line: a thin shell over the library (heavy imports inside commands).

Each command group registers its own subparser in its own module (``register(sub)``):
:mod:`~gridvision.cli.render`, :mod:`~gridvision.cli.recover`, :mod:`~gridvision.cli.calibrate`,
:mod:`~gridvision.live.cli`, :mod:`~gridvision.cli.bench`, :mod:`~gridvision.cli.tools`,
:mod:`~gridvision.cli.incremental`, :mod:`~gridvision.cli.motor`; shared options and exit statuses
are in :mod:`~gridvision.cli.common`.

May import: every gridvision subpackage (the top of the data flow).
"""

from __future__ import annotations

import argparse
import sys

from ..live import cli as live
from . import bench, calibrate, incremental, motor, recover, render, tools
from .common import DESCRIPTION, EPILOG, EXIT_ERROR, EXIT_INTERRUPTED

__all__ = ["main", "build_parser", "EXTRA_OF_MODULE", "GROUPS"]

#: the optional packages (top-level import name) -> the extra of pyproject.toml that installs them
EXTRA_OF_MODULE = {
    "trimesh": "render",
    "pyrender": "render",
    "OpenGL": "render",
    "matplotlib": "plots",
    "pyarrow": "parquet",
    "dask": "cluster",
    "distributed": "cluster",
    "zmq": "live",
    "pylsl": "live",
    "harvesters": "live-genicam",
    "mkdocs": "docs",
}

#: the command groups, in the order ``gridvision --help`` lists them
GROUPS = (render, recover, calibrate, live, bench, tools, incremental, motor)


def build_parser() -> argparse.ArgumentParser:
    """The ``gridvision`` argument parser: the top-level options, then each group's commands."""
    p = argparse.ArgumentParser(prog="gridvision", description=DESCRIPTION, epilog=EPILOG)
    from ..core.version import __version__

    p.add_argument("--version", action="version", version=f"gridvision {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.register(sub)
    from .exitnotes import apply

    return apply(p)  # each command's own exit-status note


def _message(exc: BaseException) -> str:
    """One line for an error: an OS error as ``PATH: reason``, anything else as its text."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        where = f"{exc.filename}" + (f" -> {exc.filename2}" if exc.filename2 is not None else "")
        return f"{where}: {exc.strerror}"
    if isinstance(exc, UnicodeDecodeError):
        return f"not a text file (byte {exc.start} is not UTF-8)"
    if isinstance(exc, MemoryError):
        return "out of memory (make the run smaller)"
    text = str(exc) or type(exc).__name__
    return " ".join(text.split("\n"))


def main(argv: list[str] | None = None) -> int:
    """Run ``gridvision ARGV`` (default: ``sys.argv[1:]``); returns the exit status: 0 ok, 2 bad
    input, 3 no frame ok (or fewer than ``--min-ok``), 130 interrupted."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv
    from ..core.config import ConfigError

    try:
        return args.func(args)
    except ModuleNotFoundError as exc:
        extra = EXTRA_OF_MODULE.get((exc.name or "").partition(".")[0])
        if extra is None:
            raise
        print(
            f"gridvision: error: this needs the {extra!r} extra ({exc.name} is not installed): "
            f"pip install 'gridvision[{extra}]'",
            file=sys.stderr,
        )
        return EXIT_ERROR
    except (ConfigError, ValueError, OSError, MemoryError) as exc:
        # OSError: FileExistsError, FileNotFoundError, IsADirectoryError, PermissionError, ...;
        # ValueError: UnicodeDecodeError, ResourceError (too big for this machine), FrameError
        print(f"gridvision: error: {_message(exc)}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("gridvision: interrupted; nothing partial was left in place", file=sys.stderr)
        return EXIT_INTERRUPTED
    except SystemError as exc:  # Ctrl-C inside a compiled kernel (gridvision.core.interrupt)
        from ..core.interrupt import interrupted

        if not interrupted(exc):
            raise
        print("gridvision: interrupted; nothing partial was left in place", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
