"""``gridvision`` command line: a thin shell over the library (heavy imports inside commands)."""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path

__all__ = ["main"]


# exit statuses (README, ``--help``): 0 done; 2 bad input or a refused request (nothing was
# written); 3 recover ran but too few frames came back ok (the poses CSV is written);
# 130 interrupted
EXIT_OK, EXIT_ERROR, EXIT_TOO_FEW_OK, EXIT_INTERRUPTED = 0, 2, 3, 130

EPILOG = ("exit status: 0 done; 2 bad input or a refused request (one line on stderr names the file, "
          "row or key; nothing is replaced); 3 (recover) ran but fewer frames were ok than --min-ok "
          "asks (default: none was ok); 130 interrupted")


def _argument(convert, accept, expected: str):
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


_finite_positive = _argument(float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")
_fraction = _argument(float, lambda v: math.isfinite(v) and 0.0 <= v <= 1.0, "a fraction 0..1")
_workers = _argument(int, lambda v: v >= 1, "a whole number >= 1")


def _parse_windows(items: list[str], sensor_names: list[str]) -> dict:
    from .window import Window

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


def _cmd_render(args) -> int:
    from .dataset import render_dataset
    from .rig import load_rig
    from .trajectory import load_trajectory

    rig = load_rig(args.rig)
    traj = load_trajectory(args.trajectory)
    windows = _parse_windows(args.window, [c.name for c in rig.cameras])
    s = render_dataset(rig, traj, args.out, backend=args.backend, windows=windows,
                       workers=args.workers, force=args.force, progress=not args.no_progress,
                       command=" ".join(shlex.quote(a) for a in ["gridvision", *args.argv]))
    if s.workers < args.workers:
        print(f"gridvision: --workers {args.workers} clamped to {s.workers} (usable CPUs, chunks of 16 frames, memory)",
              file=sys.stderr)
    print(f"wrote {s.frames} frames x {len(s.sensors)} sensors ({', '.join(s.sensors)}) to "
          f"{s.out_dir} in {s.seconds:.2f} s")
    return 0


def _cmd_pattern_export(args) -> int:
    from ._resources import check_memory
    from .pattern import export_pattern
    from .rig import load_rig

    rig = load_rig(args.rig)
    out = Path(args.out) if args.out else Path("patterns") / rig.name
    texels = (360.0 / args.deg_per_px) * (180.0 / args.deg_per_px)
    check_memory(texels * 260, f"a texture at --deg-per-px {args.deg_per_px:g} ({texels:.3g} texels)")
    paths = export_pattern(rig, out, deg_per_px=args.deg_per_px, force=args.force)
    for p in paths:
        print(f"wrote {p}")
    return 0


def _check_init(text: str) -> None:
    """Refuse a malformed --init before any work (a quaternion: four finite numbers of norm
    near 1)."""
    if text in ("truth", "absolute", "each"):
        return
    from ._config import check_quaternions

    try:
        q = [float(x) for x in text.split(",")]
    except ValueError:
        q = []
    if len(q) != 4:
        raise ValueError(f"--init {text!r}: expected truth, absolute, each or a quaternion w,x,y,z")
    check_quaternions([q], lambda i: f"--init {text!r}")


def _cmd_recover(args) -> int:
    from . import io as gio
    from ._resources import clamp_workers
    from .batch import recover_folder, scan_folder
    from .rig import load_rig
    from .tracking import RecoverConfig

    # everything that can be refused is refused before the run: nothing is replaced without --force
    root = Path(args.dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: not a folder")
    _check_init(args.init)
    rig = load_rig(args.rig)
    gio.check_output_file(args.out, force=args.force)
    n = len(scan_folder(root, rig, args.fps).frames)
    workers = clamp_workers(args.workers, n)
    if workers < args.workers:
        print(f"gridvision: --workers {args.workers} clamped to {workers} (usable CPUs, {n} frames)",
              file=sys.stderr)
    cfg = RecoverConfig(window="full" if args.full_frame else "quarter", solver=args.solver)
    s, _ = recover_folder(root, rig, args.out, init=args.init, start_at_rest=args.start_at_rest,
                          config=cfg, workers=workers,
                          progress=not args.no_progress, frame_rate_hz=args.fps)
    print(f"wrote {s.out_csv}: {s.frames} frames, " + ", ".join(f"{v} {k}" for k, v in s.counts.items())
          + f" in {s.seconds:.2f} s")
    ok = s.counts.get("ok", 0)
    if args.min_ok is None:
        if ok == 0:
            print(f"gridvision: no frame of {s.frames} was ok (" + ", ".join(
                f"{v} {k}" for k, v in s.counts.items() if v) + f"); see the reason column of {s.out_csv}",
                file=sys.stderr)
            return EXIT_TOO_FEW_OK
    elif ok < args.min_ok * s.frames:
        print(f"gridvision: {ok} of {s.frames} frames ok ({ok / s.frames:.1%}), fewer than --min-ok "
              f"{args.min_ok:g} asks; see the reason column of {s.out_csv}", file=sys.stderr)
        return EXIT_TOO_FEW_OK
    return EXIT_OK


def _cmd_bench(args) -> int:
    import time

    from .bench import SUITES, run_bench
    from .io import staged_directory
    from .report import case_table, write_report
    from .rig import load_rig

    rig = load_rig(args.rig)
    suites = tuple(args.suite) if args.suite else SUITES
    bad = [s for s in suites if s not in SUITES]
    if bad:
        raise ValueError(f"unknown suite {bad[0]!r} (suites: {', '.join(SUITES)})")
    t0 = time.perf_counter()
    with staged_directory(args.out, force=args.force) as tmp:
        result = run_bench(rig, suites, quick=args.quick,
                           progress=lambda s: print(f"suite {s} ...", file=sys.stderr, flush=True))
        command = " ".join(shlex.quote(a) for a in ["gridvision", *args.argv])
        data = write_report(result, rig, tmp, command, time.perf_counter() - t0)
    print("\n".join(case_table(result["cases"])))
    print(f"\nreport: {Path(args.out) / 'report.md'} (peak memory {data['peak_memory_mb']:.0f} MB, "
          f"{data['seconds']:.1f} s)")
    return 0


def _load_inc_spec(text):
    from ._config import from_mapping, load_toml
    from .incremental import IncrementalSpec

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

    from . import incremental as inc
    from . import io as gio
    from .rig import dump_toml
    from .trajectory import load_trajectory, resample

    gio.check_output_dir(args.out, force=args.force)
    spec = _load_inc_spec(args.rig)
    traj = resample(load_trajectory(args.trajectory), spec.frame_rate_hz)
    with gio.staged_directory(args.out, force=args.force) as tmp:
        if args.images:
            from . import mousesensor as ms

            m = ms.MouseSensorSpec()
            frames = ms.sensor_frames(spec, m, traj.R_stator_from_rotor)
            counts = ms.counts_from_images(spec, m, frames, traj.t_s)
            for k in range(2):
                (tmp / f"S{k + 1}").mkdir()
                lo, hi = frames[:, k].min(), frames[:, k].max()
                for i in range(len(frames)):
                    gio.write_frame(tmp / f"S{k + 1}" / f"{i:06d}.png",
                                    np.rint((frames[i, k] - lo) / (hi - lo) * 255).astype(np.uint8))
        else:
            counts = inc.simulate_counts(spec, traj.R_stator_from_rotor, traj.t_s)
        if len(counts.t_s) == 0:
            raise ValueError(f"--trajectory {args.trajectory}: one orientation gives no motion to count "
                             f"(counts are per sensor frame, between two orientations)")
        inc.write_counts(tmp / "counts.csv", counts)
        gio.write_truth(tmp / "truth.csv", traj.t_s, traj.R_stator_from_rotor, traj.label)
        gio.atomic_write_text(tmp / "incremental.toml", dump_toml({"incremental": dataclasses.asdict(spec)}))
    print(f"wrote {len(counts.t_s)} sensor frames of counts to {Path(args.out) / 'counts.csv'}")
    return 0


def _cmd_inc_recover(args) -> int:
    from . import incremental as inc
    from . import io as gio

    path = Path(args.counts)
    gio.check_output_file(args.out, force=args.force)
    spec = _load_inc_spec(args.rig or (path.parent / "incremental.toml" if (path.parent / "incremental.toml").exists()
                                       else None))
    counts = inc.read_counts(path)
    res = inc.integrate_counts(spec, counts, mode=args.mode)
    if len(res.t_s) == 0:
        per = inc.cycle_frames(spec)
        raise ValueError(f"{path}: {len(counts.t_s)} sensor frames, fewer than one computer cycle ({per} frames "
                         f"at {spec.frame_rate_hz:g} Hz, cycle_s = {spec.cycle_s:g}): no orientation to recover")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    gio.write_truth(args.out, res.t_s, res.R_stator_from_rotor())
    print(f"wrote {len(res.t_s)} orientations (one per computer cycle, mode {args.mode}) to {args.out}")
    return 0


def _cmd_inc_paper(args) -> int:
    import dataclasses
    import json

    from . import io as gio
    from . import paperstudy as ps

    gio.check_output_dir(args.out, force=args.force)
    from ._config import from_mapping, to_mapping
    from .incremental import IncrementalSpec, cycle_frames

    spec = dataclasses.replace(_load_inc_spec(args.rig), missed_count_low=args.missed_low,
                               missed_count_high=args.missed_high, axis_offset_mm=args.axis_offset_mm)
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
        md = ["# The paper's prototype, simulated", "",
              f"Prototype: R = {spec.radius_mm:g} mm, theta = {spec.theta_deg:g} deg, {spec.counts_per_mm:g} "
              f"counts/mm, {spec.frame_rate_hz:g} fps, {cyc} sensor frames per computer cycle "
              f"({1000 * cyc / spec.frame_rate_hz:.3f} ms); sensor 2 axis offset {spec.axis_offset_mm:g} mm; "
              f"missed counts on every readout of every cycle uniform in [{spec.missed_count_low:g}, "
              f"{spec.missed_count_high:g}] (0, 0: quantisation only).", "",
              "## Table 2", "",
              "Each group from rest along the slerp path (`gridvision.trajectory.table2`: the shortest rotation "
              "between the specified orientations, cosine-eased, 1 s per move, 0.5 s dwell); the value at the end "
              "of each dwell. Paper mode adds the angle increments (eq. 10, 13), so3 mode integrates the rotation; "
              "both on the same counts. Errors in deg, largest |value - specified| of the row. \"paper max err, "
              "printed\" is Table 2's own column; \"recomputed\" is the largest deviation of the paper's measured "
              "values (row Y,2 prints 0.10 where its values deviate by 0.17).", "",
              *table, "",
              "## Path and mode", "",
              "Largest row error per group (deg): along the slerp path and along the angles path (phi_X, phi_Y, "
              "phi_z each cosine-eased from step to step), in each mode.", "",
              *ps.path_summary_markdown(summary), "",
              "## Combined motion", "",
              f"Perfect counts (quantisation only) on {combined['trajectory']}: largest rotation error "
              f"{combined['max_error_deg']['paper']:.2f} deg in paper mode, {combined['max_error_deg']['so3']:.3f} "
              f"deg in so3 mode (RMS {combined['rms_error_deg']['paper']:.2f} and "
              f"{combined['rms_error_deg']['so3']:.3f}).", "",
              "## Fig. 8, as the paper describes it", "",
              *ps.fig8_markdown(fig8), "", "![fig8](fig8.png)", "",
              "## Missed-count drift (not the paper's Fig. 8)", "",
              f"Noise U({ps.FIG8_NOISE[0]:g}, {ps.FIG8_NOISE[1]:g}) counts on every readout of every cycle, "
              "integrated in paper mode over 4 s (tilt to 45 deg about X in 1 s, then spin at -20 deg/s). Its mean "
              f"is a bias of {drift['bias_rate_deg_s']:.1f} deg/s at rest; errors at 1 s (deg): "
              f"{', '.join(f'{v:.1f}' for v in drift['error_noisy_at_1s_deg'])}; at the end: "
              f"{', '.join(f'{v:.0f}' for v in drift['final_error_noisy_deg'])} (without the noise: "
              f"{', '.join(f'{v:.3f}' for v in drift['final_error_clean_deg'])}).", "",
              "![drift](drift.png)", ""]
        gio.atomic_write_text(tmp / "report.md", "\n".join(md))
        gio.atomic_write_text(tmp / "results.json", json.dumps(
            {"table2": rows, "table2_angles_path": by_path["angles"], "path_summary": summary,
             "combined_motion": combined, "fig8": fig8, "drift": drift}, indent=2))
    print("\n".join(table))
    print()
    print("\n".join(ps.path_summary_markdown(summary)))
    print(f"\ncombined motion, perfect counts: paper mode {combined['max_error_deg']['paper']:.2f} deg, "
          f"so3 mode {combined['max_error_deg']['so3']:.3f} deg")
    print("Fig. 8 (one calculation from rest): largest difference of phi "
          f"{', '.join(f'{v:.3f}' for v in fig8['at_rest']['overall_max_abs_d_phi_deg'])} deg, of r_P "
          f"{', '.join(f'{v:.0f}' for v in fig8['at_rest']['overall_max_abs_d_rP_um'])} um")
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def _cmd_demo(args) -> int:
    from . import demo

    return demo.run(Path(args.out), force=args.force)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gridvision", description=__doc__.split(":")[0], epilog=EPILOG)
    from . import __version__

    p.add_argument("--version", action="version", version=f"gridvision {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a synthetic dataset (frames + truth)")
    r.add_argument("--rig", default="patent-dual",
                   help="rig TOML file or preset (patent-dual, patent-single); default patent-dual")
    r.add_argument("--trajectory", default="demo",
                   help="trajectory: TOML/CSV file or built-in (demo, table2, random-cone, spin)")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--backend", choices=("exact", "pyrender"), default="exact")
    r.add_argument("--window", action="append", metavar="[SENSOR=]n-m:j-k",
                   help="readout window rows n..m, columns j..k (inclusive); repeat per sensor")
    r.add_argument("--workers", type=_workers, default=1,
                   help="processes (default 1; at most the usable CPUs and one per 16 frames)")
    r.add_argument("--force", action="store_true", help="replace an existing output folder")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_render)

    rc = sub.add_parser("recover", help="recover orientations from a folder of frames", epilog=EPILOG)
    rc.add_argument("dir", help="folder with <sensor>/<frame>.png|tif (the render layout)")
    rc.add_argument("--rig", required=True, help="rig TOML file or preset describing the sensors")
    rc.add_argument("--out", required=True, help="poses CSV to write (an existing file only with --force)")
    rc.add_argument("--force", action="store_true", help="replace an existing poses CSV")
    rc.add_argument("--min-ok", type=_fraction, default=None, metavar="FRACTION",
                    help="exit 3 unless at least this share (0..1) of the frames is ok; default: exit 3 "
                         "only when no frame is ok")
    rc.add_argument("--init", default="absolute",
                    help="start: truth (truth.csv's first frame, with its angular velocity), absolute "
                         "(acquire from the image, then track; default), each (acquire every frame on "
                         "its own: a folder of unrelated orientations), or a quaternion w,x,y,z of "
                         "R_stator_from_rotor. A start the image contradicts is dropped and the frame "
                         "acquired")
    rc.add_argument("--start-at-rest", action="store_true",
                    help="the joint is at rest at the start: the first frames' motion is bounded by the "
                         "rated acceleration, not the rated speed (on a plain grid at a low frame rate this "
                         "lets continuity keep the start's identity; a moving start then risks a one-cell "
                         "error)")
    rc.add_argument("--solver", choices=("lsq", "patent"), default="lsq")
    rc.add_argument("--full-frame", action="store_true",
                    help="read whole frames instead of the quarter window around the prediction")
    rc.add_argument("--fps", type=_finite_positive, default=None,
                    help="frame rate (Hz, > 0) when the folder has no truth.csv or dataset.json")
    rc.add_argument("--workers", type=_workers, default=1,
                    help="processes (default 1; at most the usable CPUs and the frames)")
    rc.add_argument("--no-progress", action="store_true")
    rc.set_defaults(func=_cmd_recover)

    b = sub.add_parser("bench", help="accuracy and speed benchmark of a sensor design")
    b.add_argument("--rig", default="patent-dual", help="rig TOML file or preset (default patent-dual)")
    b.add_argument("--suite", action="append", metavar="NAME",
                   help="table2, random, noise, spacing, window, sensors, solver, fusion, integrity "
                        "(repeat; default all)")
    b.add_argument("--quick", action="store_true", help="small cases: under a minute on one core")
    b.add_argument("--out", required=True, help="report folder (an existing non-empty one only with --force)")
    b.add_argument("--force", action="store_true", help="replace an existing report folder when the run completes")
    b.set_defaults(func=_cmd_bench)

    inc = sub.add_parser("incremental", help="the paper's dual optical-sensor incremental encoder")
    isub = inc.add_subparsers(dest="inc_command", required=True)
    si = isub.add_parser("simulate", help="counts (and sensor images) for a trajectory")
    si.add_argument("--rig", default="paper-prototype",
                    help="TOML file with an [incremental] table, or paper-prototype (Table 1)")
    si.add_argument("--trajectory", default="table2",
                    help="a built-in (demo, table2, random-cone, spin), a TOML file or a CSV, as for "
                         "gridvision render (default table2); resampled at the sensor frame rate")
    si.add_argument("--out", required=True, help="folder for counts.csv, truth.csv, incremental.toml "
                                                 "(an existing non-empty one only with --force)")
    si.add_argument("--images", action="store_true", help="render the 16 x 16 sensor images and take "
                                                          "counts from image correlation (slow)")
    si.add_argument("--force", action="store_true", help="replace an existing folder")
    si.set_defaults(func=_cmd_inc_simulate)
    ri = isub.add_parser("recover", help="orientations from a counts CSV, one per computer cycle")
    ri.add_argument("counts", help="counts CSV: t_s (s) and x1, y1, x2, y2 (whole counts per sensor frame), "
                                   "columns by header name")
    ri.add_argument("--out", required=True, help="poses CSV to write (an existing file only with --force)")
    ri.add_argument("--force", action="store_true", help="replace an existing poses CSV")
    ri.add_argument("--rig", default=None, help="default: incremental.toml beside the counts, else Table 1")
    ri.add_argument("--mode", choices=("so3", "paper"), default="so3",
                    help="so3 (default): compose each cycle's rotation on SO(3), so the error is the counts' "
                         "quantisation and noise whatever the path; paper: add the angle increments as the "
                         "paper does (eq. 10, 13), right only for one axis at a time from rest: on combined "
                         "motion it drifts even with perfect counts")
    ri.set_defaults(func=_cmd_inc_recover)
    pi = isub.add_parser("paper", help="the paper's Table 2 through the simulated prototype in both modes "
                                       "and paths, its Fig. 8 experiment, a drift study")
    pi.add_argument("--rig", default="paper-prototype",
                    help="TOML file with an [incremental] table, or paper-prototype (Table 1, the default)")
    pi.add_argument("--missed-low", type=float, default=0.0,
                    help="missed counts added to every readout of every computer cycle in the Table 2 runs: "
                         "uniform in [LOW, HIGH] counts (default 0, 0: quantisation only); the Fig. 8 "
                         "experiment always uses the paper's (-4, 0) on one calculation")
    pi.add_argument("--missed-high", type=float, default=0.0, help="see --missed-low (counts, default 0)")
    pi.add_argument("--axis-offset-mm", type=float, default=0.0,
                    help="sensor 2's optical axis passes this far from the centre, along Y (mm, default 0)")
    pi.add_argument("--out", required=True, help="report folder (an existing non-empty one only with --force)")
    pi.add_argument("--force", action="store_true", help="replace an existing report folder")
    pi.set_defaults(func=_cmd_inc_paper)

    pat = sub.add_parser("pattern", help="the grid pattern")
    psub = pat.add_subparsers(dest="pattern_command", required=True)
    e = psub.add_parser("export", help="write a printable equirectangular texture and the grid "
                                       "definition")
    e.add_argument("--rig", default="patent-dual")
    e.add_argument("--out", default=None, help="folder (default patterns/<rig name>)")
    e.add_argument("--deg-per-px", type=_finite_positive, default=0.05,
                   help="texture resolution in degrees per pixel (default 0.05)")
    e.add_argument("--force", action="store_true")
    e.set_defaults(func=_cmd_pattern_export)

    d = sub.add_parser("demo", help="small end-to-end demo on built-in defaults")
    d.add_argument("--out", default="renders/demo",
                   help="folder (default renders/demo); one that holds anything but a previous demo "
                        "only with --force")
    d.add_argument("--force", action="store_true", help="write into a folder that is not a previous demo's")
    d.set_defaults(func=_cmd_demo)
    return p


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
    from ._config import ConfigError

    try:
        return args.func(args)
    except (ConfigError, ValueError, OSError, MemoryError) as exc:
        # OSError: FileExistsError, FileNotFoundError, IsADirectoryError, PermissionError, ...;
        # ValueError: UnicodeDecodeError, ResourceError (too big for this machine), FrameError
        print(f"gridvision: error: {_message(exc)}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("gridvision: interrupted; nothing partial was left in place", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
