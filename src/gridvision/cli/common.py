"""What every command of the ``gridvision`` CLI shares: exit statuses, help texts, argparse
types, the frame-source options and the engine (``--scheduler``) choice."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

# exit statuses (README, ``--help``): 0 done; 2 bad input or a refused request (nothing was
# written); 3 recover ran but too few frames came back ok (the poses CSV is written);
# 130 interrupted
EXIT_OK, EXIT_ERROR, EXIT_TOO_FEW_OK, EXIT_INTERRUPTED = 0, 2, 3, 130
DESCRIPTION = (
    "gridvision: render, recover and benchmark the vision-based absolute orientation encoder of a "
    "spherical joint (US 5,319,577): what small CCDs see of a grid-patterned ball, and the ball's "
    "3-DOF orientation recovered from those images. Run 'gridvision COMMAND --help' for a command's "
    "options; 'python -m gridvision' is the same program."
)
EPILOG = (
    "exit status: 0 done; 2 bad input or a refused request (one line on stderr names the file, "
    "row or key; nothing is replaced); 3 (recover) ran but fewer frames were ok than --min-ok "
    "asks (default: none was ok); 130 interrupted"
)


def argument(convert, accept, expected: str):
    """An argparse type: ``convert`` the text, refuse it unless ``accept(value)``."""

    def parse(text: str):
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not accept(v):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return v

    return parse


finite_positive = argument(float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")
fraction_arg = argument(float, lambda v: math.isfinite(v) and 0.0 <= v <= 1.0, "a fraction 0..1")
workers_arg = argument(int, lambda v: v >= 1, "a whole number >= 1")
SCHEDULER_HELP = (
    "where the work runs: auto (default: this process for a small job, else a Dask LocalCluster), "
    "none (no Dask: this process, or --workers processes), local (a Dask LocalCluster of --workers "
    "worker processes, default one per usable CPU), or tcp://HOST:PORT of a running Dask scheduler "
    "(README 'Scaling out')"
)


def scheduler_arg(text: str) -> str:
    """``--scheduler``: auto, none, local or tcp://HOST:PORT (:func:`gridvision.tools.cluster.parse_scheduler`)."""
    from ..tools.cluster import parse_scheduler

    try:
        return parse_scheduler(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected auto, none, local or tcp://HOST:PORT, got {text!r}") from None


def engine_for(args, items: int, kind: str):
    """The Dask engine that ``--scheduler``/``--workers`` ask for a job of ``items`` (None: this
    process, or the command's own ``--workers`` pool); says on stderr where the work runs."""
    from ..tools.cluster import open_engine

    eng = open_engine(args.scheduler, args.workers, items, kind, progress=not args.no_progress)
    if eng is not None:
        print(f"gridvision: {kind} on Dask ({eng.address}, {plural(eng.workers, 'worker')})", file=sys.stderr)
    return eng


def plural(n: int, word: str) -> str:
    """``1 sensor``, ``2 sensors``."""
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def parse_windows(items: list[str], sensor_names: list[str]) -> dict:
    """``--window [SENSOR=]n-m:j-k`` items -> sensor name -> :class:`~gridvision.rig.Window`
    (rows n..m, columns j..k, px, inclusive); without ``SENSOR=`` the window is every sensor's."""
    from ..rig.window import Window

    windows = {}
    for item in items or []:
        if "=" in item:
            name, spec = item.split("=", 1)
            targets = [name]
        else:
            spec, targets = item, sensor_names
        w = Window.parse(spec)
        for t in targets:
            windows[t] = w
    return windows


def check_init(text: str) -> None:
    """Refuse a malformed --init before any work (a quaternion: four finite numbers of norm
    near 1)."""
    if text in ("truth", "absolute", "each"):
        return
    from ..core.config import check_quaternions

    try:
        q = [float(x) for x in text.split(",")]
    except ValueError:
        q = []
    if len(q) != 4:
        raise ValueError(f"--init {text!r}: expected truth, absolute, each or a quaternion w,x,y,z")
    check_quaternions([q], lambda i: f"--init {text!r}")


def add_frame_source_args(parser, dir_help: str | None = "folder of the recording") -> None:
    """Add the options that say where a command's frames are: ``DIR`` (optional; not added with
    ``dir_help=None``), ``--sensor NAME=PATH``, ``--fps``, ``--timestamps``, ``--window``
    (:func:`gridvision.io.sources.open_frames`); read them back with :func:`frame_source`."""
    if dir_help is not None:
        parser.add_argument(
            "dir",
            nargs="?",
            default=None,
            help=f"{dir_help}: per sensor of the rig a folder DIR/<sensor>/ of numbered frame "
            f"files (.png .tif .tiff .jpg .jpeg .bmp; the frame number is the run of digits "
            f"that changes between the names), a video DIR/<sensor>.avi|.mkv|.mp4|... or a "
            f"multi-page DIR/<sensor>.tif; dataset.json and truth.csv are used when present. "
            f"May be left out when --sensor names every source",
        )
    parser.add_argument(
        "--sensor",
        action="append",
        default=None,
        metavar="NAME=PATH",
        help="sensor NAME's frames are in PATH: a folder of numbered frame files, a video (frames "
        "0..n-1) or a multi-page TIFF (one frame per page); a relative PATH is taken from "
        "DIR when DIR is given; repeat per sensor",
    )
    parser.add_argument(
        "--fps",
        type=finite_positive,
        default=None,
        help="frame rate (Hz, > 0): time = frame number / fps, when there is no truth.csv "
        "(default: dataset.json's rate, else the videos', else 30)",
    )
    parser.add_argument(
        "--timestamps",
        default=None,
        metavar="FILE.csv",
        help="times of the frames: a CSV with columns frame,t_s (s, by header; strictly "
        "increasing; every frame needs a row); not with --fps",
    )
    parser.add_argument(
        "--window",
        action="append",
        default=None,
        metavar="[SENSOR=]n-m:j-k",
        help="the stored frames hold only this readout window of the sensor: rows n..m, "
        "columns j..k (inclusive, full-frame indices); without SENSOR= every sensor; "
        "repeat per sensor (default: dataset.json's windows, else the full sensor)",
    )


def check_frame_args(args, command: str) -> None:
    """Refuse, before anything runs, a DIR that is not a folder or neither DIR nor --sensor."""
    if args.dir is not None and not Path(args.dir).is_dir():
        raise FileNotFoundError(f"{args.dir}: not a folder")
    if args.dir is None and not args.sensor:
        raise ValueError(f"{command} needs a folder DIR or --sensor NAME=PATH for the sensors' frames")


def frame_source(args, rig, check: bool = True):
    """The :class:`gridvision.io.sources.FrameSet` that the options of :func:`add_frame_source_args`
    name; its notes (lossy formats, an assumed frame rate) go to stderr once."""
    from ..io.sources import open_frames

    names = [c.name for c in rig.cameras]
    from ..core.config import named_values

    paths = named_values(getattr(args, "sensor", None), "--sensor", "PATH", names)
    windows = parse_windows(getattr(args, "window", None), names)
    fs = open_frames(
        getattr(args, "dir", None),
        rig,
        sensor_paths=paths or None,
        fps=getattr(args, "fps", None),
        timestamps_csv=getattr(args, "timestamps", None),
        windows=windows or None,
        check=check,
    )
    for note in fs.notes:
        print(f"gridvision: note: {note}", file=sys.stderr)
    return fs
