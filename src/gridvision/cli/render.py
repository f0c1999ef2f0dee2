"""The CLI's ``render`` (synthetic datasets) and ``pattern export`` (the printable grid): :mod:`gridvision.render`."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from .common import SCHEDULER_HELP, engine_for, finite_positive, parse_windows, plural, scheduler_arg, workers_arg


def _cmd_render(args) -> int:
    from ..core.resources import ResourceError
    from ..motion.trajectory import load_trajectory
    from ..render.dataset import render_dataset
    from ..rig.spec import load_rig

    rig = load_rig(args.rig)
    traj = load_trajectory(args.trajectory)
    if args.fps is not None and len(traj) > 1:
        from ..core.resources import check_memory
        from ..motion.trajectory import resample

        span_s = float(traj.t_s[-1] - traj.t_s[0])
        n = span_s * args.fps + 1
        check_memory(n * 200, f"--fps {args.fps:g} over {span_s:g} s ({n:.3g} frames)")
        traj = resample(traj, args.fps)
    windows = parse_windows(args.window, [c.name for c in rig.cameras])
    engine = engine_for(args, len(traj), "render")
    try:
        s = render_dataset(
            rig,
            traj,
            args.out,
            backend=args.backend,
            windows=windows,
            workers=args.workers or 1,
            force=args.force,
            progress=not args.no_progress,
            command=" ".join(shlex.quote(a) for a in ["gridvision", *args.argv]),
            engine=engine,
        )
    except ResourceError as exc:
        # a render too large for memory: name the rig file that asks for it
        if exc.of_rig:
            raise ResourceError(f"{args.rig}: {exc}") from None
        raise
    finally:
        if engine is not None:
            engine.close()
    if engine is None and args.workers and s.workers < args.workers:
        print(
            f"gridvision: --workers {args.workers} clamped to {s.workers} (usable CPUs, chunks of 16 frames, memory)",
            file=sys.stderr,
        )
    print(
        f"wrote {plural(s.frames, 'frame')} x {plural(len(s.sensors), 'sensor')} ({', '.join(s.sensors)}) to "
        f"{s.out_dir} in {s.seconds:.2f} s"
    )
    return 0


def _cmd_pattern_export(args) -> int:
    import time

    from ..render.printout import PrintSpec, export_pattern
    from ..rig.spec import load_rig

    rig = load_rig(args.rig)
    spec = PrintSpec(dpi=args.dpi, n_gores=args.gores, paper=args.paper, deg_per_px=args.deg_per_px)
    out = Path(args.out) if args.out else Path("patterns") / rig.name
    t0 = time.perf_counter()
    paths = export_pattern(rig, out, spec, force=args.force, progress=not args.no_progress)
    for p in paths:
        print(f"wrote {p}")
    sheets = sum(p.name.startswith("gores-") for p in paths)
    print(
        f"pattern of {rig.name} (ball radius {rig.radius_mm:g} mm): {spec.n_gores} gores on {sheets} {spec.paper} "
        f"sheet(s) at {spec.dpi:g} dpi, texture, ball model; {time.perf_counter() - t0:.1f} s"
    )
    return 0


def register(sub) -> None:
    """Add this module's command(s) to the ``gridvision`` subparsers ``sub``."""
    r = sub.add_parser("render", help="render a synthetic dataset (frames + truth)")
    r.add_argument(
        "--rig", default="patent-dual", help="rig TOML file or preset (patent-dual, patent-single); default patent-dual"
    )
    r.add_argument(
        "--trajectory",
        default="demo",
        help="trajectory: a TOML file with a [trajectory] table, a CSV (t_s in s and one set of "
        "orientation columns, rows used as they are), or a built-in: demo (the default: the "
        "paper's Table 2 motion XY, 70 frames at 30 fps, 2.3 s), table2 (all six groups, 30 fps), "
        "random-cone (100 random orientations), spin (90 deg/s for 4 s, 30 fps), hand (6 s of a "
        "ball turned by hand, 50 fps)",
    )
    r.add_argument(
        "--out", required=True, help="output folder (there is no default; an existing non-empty one only with --force)"
    )
    r.add_argument(
        "--fps",
        type=finite_positive,
        default=None,
        help="resample the trajectory to this frame rate (Hz, > 0; slerp between its samples); "
        "default: the trajectory's own rate (a CSV's rows as they are)",
    )
    r.add_argument(
        "--backend",
        choices=("exact", "pyrender"),
        default="exact",
        help="renderer: exact (default; analytic sphere, the accuracy reference, CPU) or pyrender "
        "(textured mesh through OpenGL: OSMesa offscreen or EGL)",
    )
    r.add_argument(
        "--window",
        action="append",
        metavar="[SENSOR=]n-m:j-k",
        help="readout window rows n..m, columns j..k (inclusive, px); without SENSOR= every sensor; "
        "repeat per sensor (default: the full sensor)",
    )
    r.add_argument(
        "--workers",
        type=workers_arg,
        default=None,
        help="processes (at most the usable CPUs and one per 16 frames): with --scheduler none a process "
        "pool, with local the Dask workers; default 1 in this process, or one per usable CPU when "
        "--scheduler auto starts a cluster (from 2,000 frames)",
    )
    r.add_argument("--scheduler", type=scheduler_arg, default="auto", help=SCHEDULER_HELP)
    r.add_argument("--force", action="store_true", help="replace an existing output folder")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_render)
    pat = sub.add_parser("pattern", help="the grid pattern")
    psub = pat.add_subparsers(dest="pattern_command", required=True)
    e = psub.add_parser(
        "export",
        help="write the printable pattern: an sRGB, DPI-tagged equirectangular texture, "
        "gore sheets to cut and wrap onto the ball, a textured ball (GLB, OBJ) and "
        "the grid definition",
    )
    e.add_argument(
        "--rig",
        default="patent-dual",
        help="rig TOML file or preset whose grid and ball radius are printed (default patent-dual)",
    )
    e.add_argument(
        "--out", default=None, help="folder (default patterns/<rig name>); an existing non-empty one only with --force"
    )
    e.add_argument(
        "--dpi",
        type=float,
        default=600.0,
        help="print resolution of every PNG, dots per inch (10 .. 10000, default 600); the texture is "
        "2 pi R wide at this DPI",
    )
    e.add_argument("--gores", type=int, default=12, help="gores around the shaft (3 .. 360, default 12)")
    e.add_argument(
        "--paper",
        choices=("a4", "a3", "letter"),
        default="a4",
        help="paper of the gore sheets (default a4; 10 mm margins; portrait or landscape, whichever "
        "needs fewer sheets)",
    )
    e.add_argument(
        "--deg-per-px",
        type=finite_positive,
        default=None,
        help="texture resolution in degrees per pixel instead of --dpi (its DPI tag then makes the "
        "width 2 pi R); the gore sheets keep --dpi",
    )
    e.add_argument(
        "--force", action="store_true", help="replace an existing non-empty output folder (when the export completes)"
    )
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.set_defaults(func=_cmd_pattern_export)
