"""The CLI's ``calibrate``: a rig from a hand-turned recording (:mod:`gridvision.calibrate`)."""

from __future__ import annotations

import shlex
import sys

from .common import EPILOG, EXIT_OK, add_frame_source_args, check_frame_args, frame_source


def _cmd_calibrate(args) -> int:

    from ..calibrate.bundle import PARAMETERS, calibrate
    from ..encoder.batch import folder_frames
    from ..io import files as gio
    from ..rig.spec import load_rig, rig_to_toml

    check_frame_args(args, "calibrate")
    fix = tuple(f.strip() for f in args.fix.split(",") if f.strip()) if args.fix else ()
    bad = [f for f in fix if f not in PARAMETERS]
    if bad:
        raise ValueError(f"--fix {bad[0]!r}: not a parameter (parameters: {', '.join(PARAMETERS)})")
    home = None
    if args.home is not None:
        import numpy as np

        from ..core.config import check_quaternions
        from ..core.conventions import matrix_from_quat_wxyz

        try:
            q = np.array([float(v) for v in args.home.split(",")])
            if q.shape != (4,):
                raise ValueError
        except ValueError:
            raise ValueError(f"--home {args.home!r}: expected a quaternion w,x,y,z of R_stator_from_rotor") from None
        check_quaternions(q[None], lambda i: "--home")
        home = matrix_from_quat_wxyz(q / np.linalg.norm(q))
    nominal = load_rig(args.rig)
    out = gio.check_output_file(args.out, force=args.force)
    if args.report:
        gio.check_output_dir(args.report, force=args.force)
    fs = frame_source(args, nominal)
    n = len(fs.frames)

    def bar(stage):
        if args.no_progress:
            return None
        from tqdm import tqdm

        t = tqdm(
            total=n, desc=f"calibrate: {stage}", unit="frame", file=sys.stderr, leave=False, disable=None
        )  # drawn on a terminal only, never into a log file

        def step(i):
            t.update(1)
            if i + 1 >= n:
                t.close()

        return step

    cal = calibrate(
        nominal,
        lambda: folder_frames(nominal, fs),
        home=home,
        fix=fix if args.fix is not None else ("k3",),
        passes=args.passes,
        progress_factory=bar,
    )
    import dataclasses

    rig = dataclasses.replace(cal.rig, name=f"{nominal.name}-calibrated")
    header = (
        f"# calibrated by gridvision calibrate from {args.dir or 'the --sensor sources'} ({len(cal.frame_ids)} "
        f"frames; residual {cal.residual_px['before']:.4f} -> {cal.residual_px['after']:.4f} px)\n"
        f"# stator frame: {cal.gauge}\n"
    )
    gio.atomic_write_text(out, header + rig_to_toml(rig))
    print(
        f"wrote {out}: residual RMS {cal.residual_px['before']:.4f} px (nominal) -> "
        f"{cal.residual_px['after']:.4f} px (calibrated) over {len(cal.frame_ids)} frames; defocus blur "
        f"sigma {rig.blur.defocus_sigma_px:g} px"
        + (" (estimated)" if cal.defocus is not None else " (the nominal rig's)")
    )
    if args.report:
        from ..calibrate.report import write_report

        cmd = "gridvision " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else ""
        write_report(cal, nominal, args.report, force=args.force, command=cmd)
        print(f"wrote {args.report}/report.md")
    for w in cal.warnings:
        print(f"gridvision: warning: {w}", file=sys.stderr)
    return EXIT_OK


def register(sub) -> None:
    """Add this module's command(s) to the ``gridvision`` subparsers ``sub``."""
    ca = sub.add_parser(
        "calibrate",
        help="calibrate a rig (intrinsics, distortion, mounting) from a hand-turned recording",
        epilog=EPILOG,
    )
    add_frame_source_args(ca, "folder of the recording (the ball turned by hand; poses unknown; a few hundred frames)")
    ca.add_argument(
        "--rig",
        required=True,
        help="the nominal rig: TOML file or preset (the starting point, and the priors: docs/params.md)",
    )
    ca.add_argument(
        "--out",
        required=True,
        help="calibrated rig TOML to write (a normal rig file for recover; an existing file only with --force)",
    )
    ca.add_argument(
        "--report",
        default=None,
        metavar="DIR",
        help="write a report folder: parameters with 1-sigma, residual maps per sensor, pose-cone "
        "coverage, warnings (an existing non-empty one only with --force)",
    )
    ca.add_argument(
        "--home",
        default=None,
        metavar="w,x,y,z",
        help="the first frame's pose (quaternion of R_stator_from_rotor, e.g. 1,0,0,0 for the rest pose): "
        "fixes the stator frame; without it the sensors' mean mounting rotation is held at zero "
        "and the stator frame is the nominal one up to that unknown constant rotation",
    )
    ca.add_argument(
        "--fix",
        default=None,
        metavar="P1,P2",
        help="parameters held at their nominal values, from rot_x rot_y rot_z off_x off_y off_z fx fy cx "
        "cy k1 k2 p1 p2 k3 (default k3; give '' to adjust all)",
    )
    ca.add_argument(
        "--passes",
        type=int,
        choices=(1, 2, 3),
        default=2,
        help="associate-adjust rounds (default 2: the second measures with the first's rig)",
    )
    ca.add_argument("--force", action="store_true", help="replace an existing output TOML or report folder")
    ca.add_argument("--no-progress", action="store_true", help="no progress bars")
    ca.set_defaults(func=_cmd_calibrate)
