"""The CLI's ``recover`` (poses from a folder of frames: :mod:`gridvision.encoder`) and ``inspect``
(what recovery saw, drawn: :mod:`gridvision.tools.overlay`)."""

from __future__ import annotations

import sys
from pathlib import Path

from ..rig.spec import INTERLACED_MODES
from .common import (
    EPILOG,
    EXIT_OK,
    EXIT_TOO_FEW_OK,
    SCHEDULER_HELP,
    add_frame_source_args,
    argument,
    check_frame_args,
    check_init,
    engine_for,
    finite_positive,
    fraction_arg,
    frame_source,
    plural,
    scheduler_arg,
    workers_arg,
)


def _interlaced(rig, args):
    """The rig with ``--interlaced`` (when given) in place of its sensors' ``interlaced`` key."""
    from ..io.fields import with_interlaced

    return with_interlaced(rig, args.interlaced)


INTERLACED_HELP = (
    "interlaced video (RS-170): each stored frame holds two fields exposed half a frame interval "
    "apart ([[sensor]] field_interval_s); even-first (the even rows are exposed first) or odd-first "
    "splits every frame into its two fields, each tracked at its own time (two rows per frame, "
    "frame = 2 x stored frame + field); none: one exposure per frame, tested for combing; "
    "progressive: one exposure per frame from a camera known to expose it at once, not tested. "
    "Default: the rig's [[sensor]] interlaced"
)


def _cmd_recover(args) -> int:
    from ..core.resources import clamp_workers
    from ..encoder.batch import recover_folder
    from ..encoder.tracking import RecoverConfig
    from ..io import files as gio
    from ..rig.spec import load_rig

    # everything that can be refused is refused before the run: nothing is replaced without --force
    check_frame_args(args, "recover")
    check_init(args.init)
    rig = _interlaced(load_rig(args.rig), args)
    from ..rig.codecheck import code_window_warnings

    for w in code_window_warnings(rig, "full" if args.full_frame else "quarter"):
        print(f"gridvision: warning: {w}", file=sys.stderr)
    gio.check_output_file(args.out, force=args.force)
    fs = frame_source(args, rig)
    n = len(fs.frames)
    engine = engine_for(args, n, "recover")
    workers = clamp_workers(args.workers or 1, n)
    if engine is None and args.workers and workers < args.workers:
        print(f"gridvision: --workers {args.workers} clamped to {workers} (usable CPUs, {n} frames)", file=sys.stderr)
    cfg = RecoverConfig(
        window="full" if args.full_frame else "quarter", solver=args.solver, line_fit=args.line_fit, refine=args.refine
    )
    try:
        # keep=False: the rows go to the CSV as the chunks come; memory does not grow with the recording
        s, _ = recover_folder(
            fs.root,
            rig,
            args.out,
            init=args.init,
            start_at_rest=args.start_at_rest,
            config=cfg,
            workers=workers,
            progress=not args.no_progress,
            frame_rate_hz=args.fps,
            frames=fs,
            engine=engine,
            keep=False,
        )
    finally:
        if engine is not None:
            engine.close()
    print(
        f"wrote {s.out_csv}: {s.frames} frames, "
        + ", ".join(f"{v} {k}" for k, v in s.counts.items())
        + f" in {s.seconds:.2f} s"
    )
    ok = s.counts.get("ok", 0)
    if args.min_ok is None:
        if ok == 0:
            print(
                f"gridvision: no frame of {s.frames} was ok ("
                + ", ".join(f"{v} {k}" for k, v in s.counts.items() if v)
                + f"); see the reason column of {s.out_csv}",
                file=sys.stderr,
            )
            return EXIT_TOO_FEW_OK
    elif ok < args.min_ok * s.frames:
        print(
            f"gridvision: {ok} of {s.frames} frames ok ({ok / s.frames:.1%}), fewer than --min-ok "
            f"{args.min_ok:g} asks; see the reason column of {s.out_csv}",
            file=sys.stderr,
        )
        return EXIT_TOO_FEW_OK
    return EXIT_OK


def _cmd_inspect(args) -> int:
    from ..encoder.batch import folder_frames, start_state
    from ..encoder.tracking import RecoverConfig, Tracker
    from ..io import files as gio
    from ..rig.spec import load_rig
    from ..tools.overlay import read_poses, select_frames, write_inspection

    # everything that can be refused is refused before the run: nothing is replaced without --force
    check_frame_args(args, "inspect")
    check_init(args.init)
    rig = _interlaced(load_rig(args.rig), args)
    gio.check_output_dir(args.out, force=args.force)
    fs = frame_source(args, rig)
    frames = folder_frames(rig, fs)
    draw = select_frames(fs.frames, args.frames, args.every)
    tracker, poses, total = None, None, len(draw)
    if args.poses:
        poses = read_poses(args.poses, rig)
    else:
        init_R, init_w = start_state(args.init, fs, args.start_at_rest)
        cfg = RecoverConfig(window="full" if args.full_frame else "quarter", solver=args.solver)
        tracker = Tracker(rig, cfg, init_R=init_R, init_w_rad_s=init_w)
        total = int((fs.frames <= draw.max()).sum())
    s, _ = write_inspection(
        rig,
        frames,
        args.out,
        draw=draw,
        tracker=tracker,
        each=args.init == "each",
        poses=poses,
        force=args.force,
        scale=args.scale,
        video_fps=args.video_fps,
        progress=not args.no_progress,
        total=total,
        poses_name=Path(args.poses).name if args.poses else "poses.csv",
    )
    if s.note:
        print(f"gridvision: {s.note}", file=sys.stderr)
    print(
        f"wrote {plural(s.frames, 'frame')} x {plural(len(rig.cameras), 'sensor')} to {s.out_dir} ("
        + ", ".join(f"{v} {k}" for k, v in s.counts.items())
        + "): <sensor>/<frame>.png, contact_sheet.png"
        + (f", {s.video.name}" if s.video else "")
        + f" in {s.seconds:.2f} s"
    )
    return EXIT_OK


def register(sub) -> None:
    """Add this module's command(s) to the ``gridvision`` subparsers ``sub``."""
    rc = sub.add_parser("recover", help="recover orientations from a folder of frames", epilog=EPILOG)
    add_frame_source_args(rc, "folder of frames (the render layout, or any camera's)")
    rc.add_argument("--rig", required=True, help="rig TOML file or preset describing the sensors")
    rc.add_argument("--out", required=True, help="poses CSV to write (an existing file only with --force)")
    rc.add_argument("--force", action="store_true", help="replace an existing poses CSV")
    rc.add_argument(
        "--min-ok",
        type=fraction_arg,
        default=None,
        metavar="FRACTION",
        help="exit 3 unless at least this share (0..1) of the frames is ok; default: exit 3 only when no frame is ok",
    )
    rc.add_argument(
        "--init",
        default="absolute",
        help="start: truth (truth.csv's first frame, with its angular velocity), absolute "
        "(acquire from the image, then track; default), each (acquire every frame on "
        "its own: a folder of unrelated orientations), or a quaternion w,x,y,z of "
        "R_stator_from_rotor. A start the image contradicts is dropped and the frame "
        "acquired",
    )
    rc.add_argument(
        "--start-at-rest",
        action="store_true",
        help="the joint is at rest at the start: the first frames' motion is bounded by the "
        "rated acceleration, not the rated speed (on a plain grid at a low frame rate this "
        "lets continuity keep the start's identity; a moving start then risks a one-cell "
        "error)",
    )
    rc.add_argument(
        "--solver",
        choices=("lsq", "patent"),
        default="lsq",
        help="pose solver: lsq (default; least squares over every measured line point) or patent "
        "(the patent's element tracking and closed forms, no least squares)",
    )
    rc.add_argument(
        "--line-fit",
        choices=("centroid", "profile"),
        default="centroid",
        help="line-centre estimator: centroid (default) or profile (a fit of each line's "
        "pixel-integrated profile: less pixel-phase bias, but ~200x slower per frame in this "
        "numpy prototype; docs/limit.md)",
    )
    rc.add_argument(
        "--refine",
        choices=("none", "photometric"),
        default="none",
        help="last step of every ok frame's pose: none (default) or photometric (a Gauss-Newton fit of the "
        "windows' pixels against the rig's expected image, gain and offset estimated: at the Cramer-Rao bound "
        "on gridvision's frames, about 12 ms a frame set in the quarter window; docs/limit.md)",
    )
    rc.add_argument(
        "--full-frame",
        action="store_true",
        help="read whole frames instead of the quarter window around the prediction (default: the quarter window)",
    )
    rc.add_argument(
        "--workers",
        type=workers_arg,
        default=None,
        help="processes (at most the usable CPUs and the frames): the frames are cut into contiguous "
        "chunks, each after the first acquired and stitched onto the previous one; with --scheduler "
        "none a process pool, with local the Dask workers (chunks of 2,000 frames); default 1 in "
        "this process, or one per usable CPU when --scheduler auto starts a cluster (from 5,000 "
        "frames)",
    )
    rc.add_argument("--interlaced", choices=INTERLACED_MODES, default=None, help=INTERLACED_HELP)
    rc.add_argument("--scheduler", type=scheduler_arg, default="auto", help=SCHEDULER_HELP)
    rc.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    rc.set_defaults(func=_cmd_recover)
    ins = sub.add_parser(
        "inspect",
        epilog=EPILOG,
        help="draw what recovery sees on every frame: readout window, predicted and fitted "
        "grid, measured line points, nodes (k,j), grid element, status and reason",
    )
    add_frame_source_args(ins, "folder of frames (the render layout, or any camera's)")
    ins.add_argument("--rig", required=True, help="rig TOML file or preset describing the sensors")
    ins.add_argument(
        "--out",
        required=True,
        help="folder for <sensor>/<frame>.png, contact_sheet.png, "
        "inspect.mp4 (an existing non-empty one only with --force)",
    )
    ins.add_argument(
        "--poses",
        default=None,
        metavar="POSES.csv",
        help="draw the poses of this CSV (gridvision recover's output) instead of recovering",
    )
    ins.add_argument(
        "--init",
        default="absolute",
        help="without --poses: the start, as for recover (truth, absolute, each, w,x,y,z; default absolute)",
    )
    ins.add_argument("--start-at-rest", action="store_true", help="as for recover")
    ins.add_argument(
        "--solver", choices=("lsq", "patent"), default="lsq", help="as for recover: lsq (default) or patent"
    )
    ins.add_argument("--full-frame", action="store_true", help="as for recover")
    ins.add_argument("--interlaced", choices=INTERLACED_MODES, default=None, help="as for recover")
    ins.add_argument(
        "--frames",
        default=None,
        metavar="A:B",
        help="draw frames A to B (frame numbers, inclusive; either may be left out); recovery "
        "still tracks every frame from the first",
    )
    ins.add_argument(
        "--every", type=workers_arg, default=1, metavar="N", help="draw every N-th selected frame (default 1: all)"
    )
    ins.add_argument(
        "--scale",
        type=argument(int, lambda v: 1 <= v <= 16, "a whole number 1..16"),
        default=4,
        help="upscaling of the images (nearest neighbour; default 4)",
    )
    ins.add_argument(
        "--video-fps", type=finite_positive, default=10.0, help="frame rate of inspect.mp4 (Hz, default 10)"
    )
    ins.add_argument("--force", action="store_true", help="replace an existing output folder when the run completes")
    ins.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    ins.set_defaults(func=_cmd_inspect)
