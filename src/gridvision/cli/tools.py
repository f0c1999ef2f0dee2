"""The CLI's ``compare`` (any two pose files by time), ``demo`` (the built-in end-to-end demo) and
``warmup`` (compile the kernels): :mod:`gridvision.tools`."""

from __future__ import annotations

import sys
from pathlib import Path

from .common import EPILOG, EXIT_OK, EXIT_TOO_FEW_OK


def _cmd_compare(args) -> int:
    from ..io import files as gio
    from ..tools import compare as cm

    # everything that can be refused is refused before the work: nothing is replaced without --force
    for flag, path in (("--out", args.out), ("--json", args.json)):
        if path:
            gio.check_output_file(path, force=args.force, flag=flag)
    if args.plot:
        gio.check_output_dir(args.plot, force=args.force)
    res = cm.compare_files(args.poses, args.truth, modulo_spin=args.modulo_spin)
    print("\n".join(cm.summary_lines(res)))
    for path, text in (
        (args.out, cm.errors_csv_text(res) if args.out else ""),
        (args.json, cm.summary_json(res) if args.json else ""),
    ):
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            gio.atomic_write_text(path, text)
            print(f"wrote {path}")
    if args.plot:
        with gio.staged_directory(args.plot, force=args.force) as tmp:
            cm.plot_errors_over_time(res, tmp / "errors_over_time.png")
            cm.plot_error_histogram(res, tmp / "error_histogram.png")
        print(f"wrote {Path(args.plot) / 'errors_over_time.png'}, {Path(args.plot) / 'error_histogram.png'}")
    if not res.compared.any():
        print(
            f"gridvision: no pose of {args.poses} could be compared (no orientation, or none within the truth's "
            f"time span)",
            file=sys.stderr,
        )
        return EXIT_TOO_FEW_OK
    return EXIT_OK


def _cmd_demo(args) -> int:
    from ..tools import demo

    return demo.run(Path(args.out), force=args.force)


def _cmd_warmup(args) -> int:
    from ..tools.warmup import cache_dir, warm_up

    print(
        f"gridvision warmup: compiling the numba kernels of tracking, rendering and the motor "
        f"(cache: {cache_dir()}) ...",
        file=sys.stderr,
    )
    print(f"gridvision warmup: done in {warm_up():.1f} s; later commands load the compiled kernels", file=sys.stderr)
    return EXIT_OK


def register(sub) -> None:
    """Add this module's command(s) to the ``gridvision`` subparsers ``sub``."""
    cp = sub.add_parser(
        "compare",
        epilog=EPILOG,
        help="errors of a poses file against a truth, aligned by time (per DOF, total, by status)",
        description="Time-aligned errors of any pose file against a truth: the grid encoder's "
        "poses CSV (gridvision recover), the incremental encoder's (gridvision "
        "incremental recover), a fused estimate or a truth.csv, each read by its "
        "header. The truth is slerp-interpolated at each pose's t_s. Exit 3 when "
        "no pose could be compared.",
    )
    cp.add_argument(
        "poses",
        metavar="POSES.csv",
        help="the estimates: t_s (s) and orientation columns (qw,qx,qy,qz | rx_deg,ry_deg,rz_deg | "
        "A_deg,Phi_deg,Theta_deg,spin_deg | phi_x_deg,phi_y_deg,phi_z_deg; the first complete "
        "set in that order), with status, protection_deg and spin_ambiguity_deg used when present",
    )
    cp.add_argument(
        "truth",
        metavar="TRUTH.csv",
        help="the truth, same columns, an orientation on every row, times strictly increasing",
    )
    cp.add_argument(
        "--out",
        default=None,
        metavar="ERRORS.csv",
        help="write the per-row errors (deg) as CSV (default: none; an existing file only with --force)",
    )
    cp.add_argument(
        "--json",
        default=None,
        metavar="SUMMARY.json",
        help="write the statistics per status (deg) as JSON (default: none; an existing file only with --force)",
    )
    cp.add_argument(
        "--plot",
        default=None,
        metavar="DIR",
        help="write errors_over_time.png and error_histogram.png into DIR (default: no plots; an "
        "existing non-empty DIR only with --force)",
    )
    cp.add_argument(
        "--modulo-spin",
        action="store_true",
        help="compare an ambiguous row with spin_ambiguity_deg s > 0 as the nearest of the poses s "
        "apart about the shaft (default: as it is)",
    )
    cp.add_argument("--force", action="store_true", help="replace existing output files or plot folder")
    cp.set_defaults(func=_cmd_compare)
    d = sub.add_parser("demo", help="small end-to-end demo on built-in defaults")
    d.add_argument(
        "--out",
        default="renders/demo",
        help="folder (default renders/demo); one that holds anything but a previous demo only with --force",
    )
    d.add_argument("--force", action="store_true", help="write into a folder that is not a previous demo's")
    d.set_defaults(func=_cmd_demo)
    wu = sub.add_parser(
        "warmup",
        help="compile the numba kernels once (./run's install step does it), so that no later command pays the compile",
    )
    wu.set_defaults(func=_cmd_warmup)
