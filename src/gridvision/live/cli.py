"""``gridvision live``: track live frames and send every estimate on streams (docs/live.md).

Everything that can be refused is refused before the run starts (a bad source spec or stream
URL, an unknown sensor, device or host, a port in use, an existing ``--out`` without
``--force``), each with one line naming it.  SIGINT and SIGTERM end the run cleanly: the
output file is completed and renamed into place, the summary printed, exit status 0.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from array import array

__all__ = ["register", "run"]

_STATUS_EVERY_S = 0.5


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``live`` command to ``gridvision``'s subparsers."""
    p = subparsers.add_parser(
        "live",
        help="track live frames (cameras, a replayed recording, the renderer) and stream the poses",
        description="Track frames as they are captured, with the stages of recover, and send every frame's "
        "pose on streams as it is computed; latency is t_sent - t_capture on one monotonic clock "
        "(docs/live.md).",
    )
    p.add_argument("--rig", required=True, help="rig TOML file or preset describing the sensors")
    p.add_argument(
        "--source",
        action="append",
        required=True,
        metavar="NAME=SPEC",
        help="a sensor's frames, one per sensor: replay:PATH[@FPS][#n-m:j-k] (a recording folder or "
        "a sensor's frames/video, in real time; #: the window the frames hold), sim:TRAJECTORY[@FPS] "
        "(the renderer at the window's readout rate), opencv:INDEX|URL|PIPELINE[#n-m:j-k], "
        "genicam:PRODUCER.cti[#SERIAL] (docs/live.md)",
    )
    p.add_argument(
        "--init",
        default="absolute",
        help="start: absolute (acquire from the image; default) or a quaternion w,x,y,z of R_stator_from_rotor",
    )
    p.add_argument(
        "--start-at-rest",
        action="store_true",
        help="as for recover: the joint is at rest at the given start (the first frames' motion is "
        "bounded by the rated acceleration)",
    )
    p.add_argument(
        "--stream",
        action="append",
        default=[],
        metavar="URL",
        help="send every record here (repeatable): udp://HOST:PORT (JSON), zmq+tcp://HOST:PORT (PUB), "
        "lsl:NAME, serial:DEVICE@BAUD (binary), fictrac+udp://HOST:PORT (FicTrac's line)",
    )
    p.add_argument(
        "--fields",
        action="append",
        default=[],
        metavar="COL[,COL...]",
        help="poses-CSV columns (docs/schema.md) added to every JSON record of udp:// and zmq+tcp:// streams, "
        "e.g. --fields spin_deg,std_x_deg,points_Q1 (repeatable)",
    )
    p.add_argument(
        "--out",
        default=None,
        metavar="FILE",
        help="poses file written as the run goes (.csv, or .parquet): FILE.partial, flushed at least "
        "every second, renamed to FILE at the end (an existing FILE only with --force)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument(
        "--on-source-end",
        choices=("stop", "retry"),
        default="stop",
        help="when a source ends or a camera is unplugged: stop the run (default) or reopen it",
    )
    p.add_argument(
        "--queue",
        type=int,
        default=2,
        metavar="N",
        help="frame sets waiting for the tracker at most; beyond, the oldest is dropped (default 2)",
    )
    p.add_argument(
        "--solver",
        choices=("lsq", "patent"),
        default="lsq",
        help="pose solver, as for recover: lsq (default) or patent",
    )
    p.add_argument(
        "--refine",
        choices=("none", "photometric"),
        default="none",
        help="as for recover: none (default) or photometric (about 12 ms a frame set: for slow cameras)",
    )
    p.add_argument("--full-frame", action="store_true", help="as for recover")
    p.add_argument("--no-progress", action="store_true", help="no status line on stderr")
    p.set_defaults(func=run)
    return p


def _pct(values, q: float) -> float:
    import numpy as np

    return float(np.percentile(np.frombuffer(values, dtype=float), q)) if len(values) else float("nan")


def summary_lines(stats, lat: array, streams: list) -> list:
    """The run's summary: frames, rate, latency, statuses, drops, per stream."""
    wall = max(stats.t_end_s - stats.t_start_s, 1e-9)
    n = stats.frames
    lines = [
        f"live: {n} frame sets in {wall:.2f} s ({n / wall:.1f} fps), CPU {stats.cpu_s / wall:.0%} of one core",
        "  statuses: " + ", ".join(f"{v} {k}" for k, v in stats.counts.items()),
        f"  latency t_sent - t_capture: p50 {_pct(lat, 50) * 1e3:.3f} ms, p99 {_pct(lat, 99) * 1e3:.3f} ms, "
        f"max {(max(lat) if len(lat) else float('nan')) * 1e3:.3f} ms",
        f"  dropped (tracker behind): {stats.dropped}; unpaired frames: {stats.unpaired}; capture-time faults: "
        f"{stats.clock_faults}" + (f"; sources reopened: {stats.restarts}" if stats.restarts else ""),
        "  captured: "
        + ", ".join(f"{k} {v}" for k, v in stats.captured.items())
        + (
            "; skipped by the sources (behind real time): " + ", ".join(f"{k} {v}" for k, v in stats.skipped.items())
            if stats.skipped
            else ""
        ),
    ]
    if stats.ended:
        lines.append("  sources ended: " + "; ".join(dict.fromkeys(stats.ended)))
    lines += ["  " + s.summary() for s in streams]
    return lines


class _StatusLine:
    """The terminal's status line, redrawn every :data:`_STATUS_EVERY_S`: fps, latency, share ok, drops."""

    def __init__(self, stats):
        self.stats = stats
        self.n = self.ok = 0
        self.lat: list = []
        self.next_s = None

    def add(self, le) -> None:
        """Count one estimate; redraw when the interval has passed."""
        self.n += 1
        self.ok += le.estimate.status == "ok"
        self.lat.append(le.t_sent_s - le.t_capture_s)
        now = time.monotonic()
        if self.next_s is None:  # the first frame set (after the warm-up)
            self.next_s = now + _STATUS_EVERY_S
        elif now >= self.next_s:
            import numpy as np

            span = now - self.next_s + _STATUS_EVERY_S
            p50, p99 = np.percentile(self.lat, [50, 99]) * 1e3
            sys.stderr.write(
                f"\r{self.n / span:7.1f} fps  latency p50 {p50:6.2f} ms p99 {p99:6.2f} ms  "
                f"ok {self.ok / self.n:6.1%}  drops {self.stats.dropped}  unpaired {self.stats.unpaired}   "
            )
            sys.stderr.flush()
            self.n = self.ok = 0
            self.lat = []
            self.next_s = now + _STATUS_EVERY_S


def _prepare(args):
    """Everything refused before the run: (rig, sources, init_R, streams, record fields)."""
    from .. import io as gio
    from ..core.config import named_values
    from ..rig import load_rig
    from .engine import check_one_exposure, parse_init
    from .sources import open_sources
    from .streams import check_fields, open_stream

    rig = load_rig(args.rig)
    check_one_exposure(rig)
    names = [c.name for c in rig.cameras]
    specs = named_values(args.source, "--source", "SPEC", names)
    init_R = parse_init(args.init)
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration {args.duration:g}: expected seconds > 0")
    if args.queue < 1:
        raise ValueError(f"--queue {args.queue}: expected at least 1")
    fields = check_fields(rig, ",".join(args.fields).split(",")) if args.fields else ()
    if args.out is not None:
        gio.check_output_file(args.out, force=args.force)
    sources = open_sources(rig, specs)
    for s in sources.values():
        for note in getattr(s, "notes", ()):
            print(f"gridvision: note: {note}", file=sys.stderr)
    streams = []
    try:
        for url in args.stream:
            streams.append(open_stream(url, rig))
    except BaseException:
        for s in streams:
            s.close()
        raise
    return rig, sources, init_R, streams, fields


def _close_all(streams: list, out, failed: bool) -> list:
    """Close every stream (the output file aborted when the run failed: FILE is only ever a
    complete run's); the errors' texts."""
    errors = []
    for s in streams:
        try:
            if failed and s is out:
                s.abort()
            else:
                s.close()
        except OSError as exc:
            errors.append(str(exc))
    return errors


def run(args) -> int:
    """The ``live`` command's handler."""
    from ..encoder.tracking import RecoverConfig
    from .engine import LiveStats, track
    from .streams import FileStream, record_of

    rig, sources, init_R, streams, fields = _prepare(args)
    cfg = RecoverConfig(window="full" if args.full_frame else "quarter", solver=args.solver, refine=args.refine)
    stop = threading.Event()
    stats = LiveStats()
    got = {"signal": None}

    def on_signal(signum, frame):
        got["signal"] = signal.Signals(signum).name
        stop.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    status = _StatusLine(stats) if not args.no_progress and sys.stderr.isatty() else None
    lat = array("d")
    out = None
    all_streams = list(streams)
    try:
        gen = track(
            rig,
            sources,
            init_R,
            config=cfg,
            queue_frames=args.queue,
            duration_s=args.duration,
            on_source_end=args.on_source_end,
            stop=stop,
            stats=stats,
            start_at_rest=args.start_at_rest,
        )
        try:
            for le in gen:
                if out is None and args.out is not None:
                    out = FileStream(args.out, rig, stats.t_start_s)
                    all_streams.append(out)
                rec = record_of(le, fields, rig, stats.t_start_s)
                for s in streams:
                    s.send(rec)
                if out is not None:
                    out.send(rec)
                lat.append(le.t_sent_s - le.t_capture_s)
                if status is not None:
                    status.add(le)
        finally:
            gen.close()
            if status is not None:
                sys.stderr.write("\n")
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        if out is None and args.out is not None and sys.exc_info()[0] is None:
            # a run that ended cleanly with no frame still leaves its (empty) file
            out = FileStream(args.out, rig, stats.t_start_s)
            all_streams.append(out)
        errors = _close_all(all_streams, out, sys.exc_info()[0] is not None)
    if got["signal"]:
        print(f"live: stopped by {got['signal']}")
    for line in summary_lines(stats, lat, all_streams):
        print(line)
    sys.stdout.flush()
    if errors:
        raise OSError(errors[0])
    if not got["signal"] and stats.counts.get("ok", 0) == 0:
        # a run where nothing worked is not a success (a run stopped by a signal is the user's choice)
        print(
            f"gridvision: no frame set of {stats.frames} came back ok; see the reason column of the poses "
            f"file (--out) or the statuses above",
            file=sys.stderr,
        )
        return 3
    return 0
