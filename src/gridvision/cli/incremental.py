"""The CLI's ``incremental simulate / recover / paper``: the paper's optical-sensor encoder
(:mod:`gridvision.incremental`)."""

from __future__ import annotations

import sys
from pathlib import Path


def _load_inc_spec(text):
    from ..core.config import from_mapping, load_toml
    from ..incremental.model import IncrementalSpec

    if text in (None, "paper-prototype"):
        return IncrementalSpec()
    data = load_toml(text)
    extra = sorted(set(data) - {"incremental"})
    if extra:
        raise ValueError(f"{text}: unknown table [{extra[0]}] (expected [incremental])")
    return from_mapping(IncrementalSpec, data.get("incremental", {}), str(text), "incremental")


def _cmd_inc_simulate(args) -> int:
    import dataclasses

    import numpy as np

    from ..incremental import model as inc
    from ..io import files as gio
    from ..motion.trajectory import load_trajectory, resample
    from ..rig.spec import dump_toml

    gio.check_output_dir(args.out, force=args.force)
    spec = _load_inc_spec(args.rig)
    traj = resample(load_trajectory(args.trajectory), spec.frame_rate_hz)
    with gio.staged_directory(args.out, force=args.force) as tmp:
        if args.images:
            from ..incremental import mousesensor as ms

            m = ms.MouseSensorSpec()
            if not args.no_progress:
                print(f"rendering {len(traj)} frames of the two 16 x 16 sensors ...", file=sys.stderr, flush=True)
            frames = ms.sensor_frames(spec, m, traj.R_stator_from_rotor)
            counts = ms.counts_from_images(spec, m, frames, traj.t_s, progress=not args.no_progress)
            bar = None
            if not args.no_progress:
                from tqdm import tqdm

                bar = tqdm(total=2 * len(frames), desc="writing S1/, S2/", unit="frame", file=sys.stderr, disable=None)
            for k in range(2):
                (tmp / f"S{k + 1}").mkdir()
                lo, hi = frames[:, k].min(), frames[:, k].max()
                for i in range(len(frames)):
                    if bar is not None:
                        bar.update(1)
                    gio.write_frame(
                        tmp / f"S{k + 1}" / f"{i:06d}.png",
                        np.rint((frames[i, k] - lo) / (hi - lo) * 255).astype(np.uint8),
                    )
            if bar is not None:
                bar.close()
        else:
            counts = inc.simulate_counts(spec, traj.R_stator_from_rotor, traj.t_s)
        if len(counts.t_s) == 0:
            raise ValueError(
                f"--trajectory {args.trajectory}: one orientation gives no motion to count "
                f"(counts are per sensor frame, between two orientations)"
            )
        inc.write_counts(tmp / "counts.csv", counts)
        gio.write_truth(tmp / "truth.csv", traj.t_s, traj.R_stator_from_rotor, traj.label)
        gio.atomic_write_text(tmp / "incremental.toml", dump_toml({"incremental": dataclasses.asdict(spec)}))
    print(f"wrote {len(counts.t_s)} sensor frames of counts to {Path(args.out) / 'counts.csv'}")
    return 0


def _cmd_inc_recover(args) -> int:
    from ..incremental import model as inc
    from ..io import files as gio

    path = Path(args.counts)
    gio.check_output_file(args.out, force=args.force)
    spec = _load_inc_spec(
        args.rig or (path.parent / "incremental.toml" if (path.parent / "incremental.toml").exists() else None)
    )
    counts = inc.read_counts(path)
    res = inc.integrate_counts(spec, counts, mode=args.mode)
    if len(res.t_s) == 0:
        per = inc.cycle_frames(spec)
        raise ValueError(
            f"{path}: {len(counts.t_s)} sensor frames, fewer than one computer cycle ({per} frames "
            f"at {spec.frame_rate_hz:g} Hz, cycle_s = {spec.cycle_s:g}): no orientation to recover"
        )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    gio.write_truth(args.out, res.t_s, res.R_stator_from_rotor())
    print(f"wrote {len(res.t_s)} orientations (one per computer cycle, mode {args.mode}) to {args.out}")
    return 0


def _cmd_inc_paper(args) -> int:
    import dataclasses
    import json

    from ..incremental import paperstudy as ps
    from ..io import files as gio

    gio.check_output_dir(args.out, force=args.force)
    from ..core.config import from_mapping, to_mapping
    from ..incremental.model import IncrementalSpec, cycle_frames

    if args.missed_low > args.missed_high:
        raise ValueError(
            f"--missed-low {args.missed_low:g} is above --missed-high {args.missed_high:g} (counts; "
            f"the missed counts are uniform in [--missed-low, --missed-high])"
        )

    spec = dataclasses.replace(
        _load_inc_spec(args.rig),
        missed_count_low=args.missed_low,
        missed_count_high=args.missed_high,
        axis_offset_mm=args.axis_offset_mm,
    )
    # the options go through the same range checks as the file's keys
    spec = from_mapping(IncrementalSpec, to_mapping(spec), "command line", "incremental")
    by_path = {p: ps.reproduce_table2(spec, path=p) for p in ps.PATHS}
    rows = by_path["slerp"]
    summary = ps.path_summary(by_path)
    combined = ps.combined_motion_study(spec)
    with gio.staged_directory(args.out, force=args.force) as tmp:
        fig8 = ps.fig8_paper(spec, path=tmp / "fig8.png")
        drift = ps.missed_count_drift_study(spec, tmp / "drift.png")
        table = ps.table2_markdown(rows)
        cyc = cycle_frames(spec)
        md = [
            "# The paper's prototype, simulated",
            "",
            f"Prototype: R = {spec.radius_mm:g} mm, theta = {spec.theta_deg:g} deg, {spec.counts_per_mm:g} "
            f"counts/mm, {spec.frame_rate_hz:g} fps, {cyc} sensor frames per computer cycle "
            f"({1000 * cyc / spec.frame_rate_hz:.3f} ms); sensor 2 axis offset {spec.axis_offset_mm:g} mm; "
            f"missed counts on every readout of every cycle uniform in [{spec.missed_count_low:g}, "
            f"{spec.missed_count_high:g}] (0, 0: quantisation only).",
            "",
            "## Table 2",
            "",
            "Each group from rest along the slerp path (`gridvision.motion.trajectory.table2`: the shortest rotation "
            "between the specified orientations, cosine-eased, 1 s per move, 0.5 s dwell); the value at the end "
            "of each dwell. Paper mode adds the angle increments (eq. 10, 13), so3 mode integrates the rotation; "
            'both on the same counts. Errors in deg, largest |value - specified| of the row. "paper max err, '
            'printed" is Table 2\'s own column; "recomputed" is the largest deviation of the paper\'s measured '
            "values (row Y,2 prints 0.10 where its values deviate by 0.17).",
            "",
            *table,
            "",
            "## Path and mode",
            "",
            "Largest row error per group (deg): along the slerp path and along the angles path (phi_X, phi_Y, "
            "phi_z each cosine-eased from step to step), in each mode.",
            "",
            *ps.path_summary_markdown(summary),
            "",
            "## Combined motion",
            "",
            f"Perfect counts (quantisation only) on {combined['trajectory']}: largest rotation error "
            f"{combined['max_error_deg']['paper']:.2f} deg in paper mode, {combined['max_error_deg']['so3']:.3f} "
            f"deg in so3 mode (RMS {combined['rms_error_deg']['paper']:.2f} and "
            f"{combined['rms_error_deg']['so3']:.3f}).",
            "",
            "## Fig. 8, as the paper describes it",
            "",
            *ps.fig8_markdown(fig8),
            "",
            "![fig8](fig8.png)",
            "",
            "## Missed-count drift (not the paper's Fig. 8)",
            "",
            f"Noise U({ps.FIG8_NOISE[0]:g}, {ps.FIG8_NOISE[1]:g}) counts on every readout of every cycle, "
            "integrated in paper mode over 4 s (tilt to 45 deg about X in 1 s, then spin at -20 deg/s). Its mean "
            f"is a bias of {drift['bias_rate_deg_s']:.1f} deg/s at rest; errors at 1 s (deg): "
            f"{', '.join(f'{v:.1f}' for v in drift['error_noisy_at_1s_deg'])}; at the end: "
            f"{', '.join(f'{v:.0f}' for v in drift['final_error_noisy_deg'])} (without the noise: "
            f"{', '.join(f'{v:.3f}' for v in drift['final_error_clean_deg'])}).",
            "",
            "![drift](drift.png)",
            "",
        ]
        gio.atomic_write_text(tmp / "report.md", "\n".join(md))
        gio.atomic_write_text(
            tmp / "results.json",
            json.dumps(
                {
                    "table2": rows,
                    "table2_angles_path": by_path["angles"],
                    "path_summary": summary,
                    "combined_motion": combined,
                    "fig8": fig8,
                    "drift": drift,
                },
                indent=2,
            ),
        )
    print("\n".join(table))
    print()
    print("\n".join(ps.path_summary_markdown(summary)))
    print(
        f"\ncombined motion, perfect counts: paper mode {combined['max_error_deg']['paper']:.2f} deg, "
        f"so3 mode {combined['max_error_deg']['so3']:.3f} deg"
    )
    print(
        "Fig. 8 (one calculation from rest): largest difference of phi "
        f"{', '.join(f'{v:.3f}' for v in fig8['at_rest']['overall_max_abs_d_phi_deg'])} deg, of r_P "
        f"{', '.join(f'{v:.0f}' for v in fig8['at_rest']['overall_max_abs_d_rP_um'])} um"
    )
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def register(sub) -> None:
    """Add this module's command(s) to the ``gridvision`` subparsers ``sub``."""
    inc = sub.add_parser("incremental", help="the paper's dual optical-sensor incremental encoder")
    isub = inc.add_subparsers(dest="inc_command", required=True)
    si = isub.add_parser("simulate", help="counts (and sensor images) for a trajectory")
    si.add_argument(
        "--rig",
        default="paper-prototype",
        help="TOML file with an [incremental] table (docs/params.md), or paper-prototype (the "
        "default: the paper's Table 1, R = 75 mm, 1,500 fps)",
    )
    si.add_argument(
        "--trajectory",
        default="table2",
        help="a built-in (demo, table2, random-cone, spin), a TOML file or a CSV, as for "
        "gridvision render (default table2); resampled at the sensor frame rate",
    )
    si.add_argument(
        "--out",
        required=True,
        help="folder for counts.csv, truth.csv, incremental.toml (an existing non-empty one only with --force)",
    )
    si.add_argument(
        "--images",
        action="store_true",
        help="render the 16 x 16 sensor images (written to S1/, S2/) and take the counts from image "
        "registration (Lucas-Kanade) instead of the kinematic count model (slow: about 30 s "
        "for the default table2)",
    )
    si.add_argument("--force", action="store_true", help="replace an existing folder")
    si.add_argument("--no-progress", action="store_true", help="no progress bars on stderr (--images)")
    si.set_defaults(func=_cmd_inc_simulate)
    ri = isub.add_parser("recover", help="orientations from a counts CSV, one per computer cycle")
    ri.add_argument(
        "counts", help="counts CSV: t_s (s) and x1, y1, x2, y2 (whole counts per sensor frame), columns by header name"
    )
    ri.add_argument("--out", required=True, help="poses CSV to write (an existing file only with --force)")
    ri.add_argument("--force", action="store_true", help="replace an existing poses CSV")
    ri.add_argument(
        "--rig",
        default=None,
        help="TOML file with an [incremental] table, or paper-prototype (default: incremental.toml "
        "beside the counts, else the paper's Table 1)",
    )
    ri.add_argument(
        "--mode",
        choices=("so3", "paper"),
        default="so3",
        help="so3 (default): compose each cycle's rotation on SO(3), so the error is the counts' "
        "quantisation and noise whatever the path; paper: add the angle increments as the "
        "paper does (eq. 10, 13), right only for one axis at a time from rest: on combined "
        "motion it drifts even with perfect counts",
    )
    ri.set_defaults(func=_cmd_inc_recover)
    pi = isub.add_parser(
        "paper",
        help="the paper's Table 2 through the simulated prototype in both modes "
        "and paths, its Fig. 8 experiment, a drift study",
    )
    pi.add_argument(
        "--rig",
        default="paper-prototype",
        help="TOML file with an [incremental] table, or paper-prototype (the default: the paper's Table 1)",
    )
    pi.add_argument(
        "--missed-low",
        type=float,
        default=0.0,
        metavar="COUNTS",
        help="lower end of the missed counts (in counts, -100 .. 100 and at most --missed-high; "
        "default 0) added "
        "to every readout of every computer cycle in the Table 2 runs: uniform in "
        "[--missed-low, --missed-high] counts (default 0, 0: quantisation only); the Fig. 8 "
        "experiment always uses the paper's (-4, 0) on one calculation",
    )
    pi.add_argument(
        "--missed-high",
        type=float,
        default=0.0,
        metavar="COUNTS",
        help="upper end of the missed counts (in counts, -100 .. 100; default 0); see --missed-low",
    )
    pi.add_argument(
        "--axis-offset-mm",
        type=float,
        default=0.0,
        help="sensor 2's optical axis passes this far from the centre, along Y (mm, default 0)",
    )
    pi.add_argument("--out", required=True, help="report folder (an existing non-empty one only with --force)")
    pi.add_argument("--force", action="store_true", help="replace an existing report folder")
    pi.set_defaults(func=_cmd_inc_paper)
