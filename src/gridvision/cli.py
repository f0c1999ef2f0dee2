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

DESCRIPTION = ("gridvision: render, recover and benchmark the vision-based absolute orientation encoder of a "
               "spherical joint (US 5,319,577): what small CCDs see of a grid-patterned ball, and the ball's "
               "3-DOF orientation recovered from those images. Run 'gridvision COMMAND --help' for a command's "
               "options; 'python -m gridvision' is the same program.")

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


_SCHEDULER_HELP = ("where the work runs: auto (default: this process for a small job, else a Dask LocalCluster), "
                   "none (no Dask: this process, or --workers processes), local (a Dask LocalCluster of --workers "
                   "worker processes, default one per usable CPU), or tcp://HOST:PORT of a running Dask scheduler "
                   "(README 'Scaling out')")


def _scheduler(text: str) -> str:
    """``--scheduler``: auto, none, local or tcp://HOST:PORT (:func:`gridvision.cluster.parse_scheduler`)."""
    from .cluster import parse_scheduler

    try:
        return parse_scheduler(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected auto, none, local or tcp://HOST:PORT, got {text!r}") from None


def _engine(args, items: int, kind: str):
    """The Dask engine that ``--scheduler``/``--workers`` ask for a job of ``items`` (None: this
    process, or the command's own ``--workers`` pool); says on stderr where the work runs."""
    from .cluster import open_engine

    eng = open_engine(args.scheduler, args.workers, items, kind, progress=not args.no_progress)
    if eng is not None:
        print(f"gridvision: {kind} on Dask ({eng.address}, {_plural(eng.workers, 'worker')})", file=sys.stderr)
    return eng


def _plural(n: int, word: str) -> str:
    """``1 sensor``, ``2 sensors``."""
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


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
    if args.fps is not None and len(traj) > 1:
        from ._resources import check_memory
        from .trajectory import resample

        span_s = float(traj.t_s[-1] - traj.t_s[0])
        n = span_s * args.fps + 1
        check_memory(n * 200, f"--fps {args.fps:g} over {span_s:g} s ({n:.3g} frames)")
        traj = resample(traj, args.fps)
    windows = _parse_windows(args.window, [c.name for c in rig.cameras])
    engine = _engine(args, len(traj), "render")
    try:
        s = render_dataset(rig, traj, args.out, backend=args.backend, windows=windows,
                           workers=args.workers or 1, force=args.force, progress=not args.no_progress,
                           command=" ".join(shlex.quote(a) for a in ["gridvision", *args.argv]), engine=engine)
    finally:
        if engine is not None:
            engine.close()
    if engine is None and args.workers and s.workers < args.workers:
        print(f"gridvision: --workers {args.workers} clamped to {s.workers} (usable CPUs, chunks of 16 frames, memory)",
              file=sys.stderr)
    print(f"wrote {_plural(s.frames, 'frame')} x {_plural(len(s.sensors), 'sensor')} ({', '.join(s.sensors)}) to "
          f"{s.out_dir} in {s.seconds:.2f} s")
    return 0


def _cmd_pattern_export(args) -> int:
    import time

    from .printout import PrintSpec, export_pattern
    from .rig import load_rig

    rig = load_rig(args.rig)
    spec = PrintSpec(dpi=args.dpi, n_gores=args.gores, paper=args.paper, deg_per_px=args.deg_per_px)
    out = Path(args.out) if args.out else Path("patterns") / rig.name
    t0 = time.perf_counter()
    paths = export_pattern(rig, out, spec, force=args.force, progress=not args.no_progress)
    for p in paths:
        print(f"wrote {p}")
    sheets = sum(p.name.startswith("gores-") for p in paths)
    print(f"pattern of {rig.name} (ball radius {rig.radius_mm:g} mm): {spec.n_gores} gores on {sheets} {spec.paper} "
          f"sheet(s) at {spec.dpi:g} dpi, texture, ball model; {time.perf_counter() - t0:.1f} s")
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


def _add_frame_source_args(parser, dir_help: str | None = "folder of the recording") -> None:
    """Add the options that say where a command's frames are: ``DIR`` (optional; not added with
    ``dir_help=None``), ``--sensor NAME=PATH``, ``--fps``, ``--timestamps``, ``--window``
    (:func:`gridvision.sources.open_frames`); read them back with :func:`_frame_source`."""
    if dir_help is not None:
        parser.add_argument("dir", nargs="?", default=None,
                            help=f"{dir_help}: per sensor of the rig a folder DIR/<sensor>/ of numbered frame "
                                 f"files (.png .tif .tiff .jpg .jpeg .bmp; the frame number is the run of digits "
                                 f"that changes between the names), a video DIR/<sensor>.avi|.mkv|.mp4|... or a "
                                 f"multi-page DIR/<sensor>.tif; dataset.json and truth.csv are used when present. "
                                 f"May be left out when --sensor names every source")
    parser.add_argument("--sensor", action="append", default=None, metavar="NAME=PATH",
                        help="sensor NAME's frames are in PATH: a folder of numbered frame files, a video (frames "
                             "0..n-1) or a multi-page TIFF (one frame per page); a relative PATH is taken from "
                             "DIR when DIR is given; repeat per sensor")
    parser.add_argument("--fps", type=_finite_positive, default=None,
                        help="frame rate (Hz, > 0): time = frame number / fps, when there is no truth.csv "
                             "(default: dataset.json's rate, else the videos', else 30)")
    parser.add_argument("--timestamps", default=None, metavar="FILE.csv",
                        help="times of the frames: a CSV with columns frame,t_s (s, by header; strictly "
                             "increasing; every frame needs a row); not with --fps")
    parser.add_argument("--window", action="append", default=None, metavar="[SENSOR=]n-m:j-k",
                        help="the stored frames hold only this readout window of the sensor: rows n..m, "
                             "columns j..k (inclusive, full-frame indices); without SENSOR= every sensor; "
                             "repeat per sensor (default: dataset.json's windows, else the full sensor)")


def _check_frame_args(args, command: str) -> None:
    """Refuse, before anything runs, a DIR that is not a folder or neither DIR nor --sensor."""
    if args.dir is not None and not Path(args.dir).is_dir():
        raise FileNotFoundError(f"{args.dir}: not a folder")
    if args.dir is None and not args.sensor:
        raise ValueError(f"{command} needs a folder DIR or --sensor NAME=PATH for the sensors' frames")


def _frame_source(args, rig, check: bool = True):
    """The :class:`gridvision.sources.FrameSet` that the options of :func:`_add_frame_source_args`
    name; its notes (lossy formats, an assumed frame rate) go to stderr once."""
    from .sources import open_frames

    names = [c.name for c in rig.cameras]
    paths = {}
    for item in getattr(args, "sensor", None) or []:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--sensor {item!r}: expected NAME=PATH (sensors: {', '.join(names)})")
        if name in paths:
            raise ValueError(f"--sensor {name}= given twice ({paths[name]} and {path})")
        paths[name] = path
    windows = _parse_windows(getattr(args, "window", None), names)
    fs = open_frames(getattr(args, "dir", None), rig, sensor_paths=paths or None, fps=getattr(args, "fps", None),
                     timestamps_csv=getattr(args, "timestamps", None), windows=windows or None, check=check)
    for note in fs.notes:
        print(f"gridvision: note: {note}", file=sys.stderr)
    return fs


def _cmd_recover(args) -> int:
    from . import io as gio
    from ._resources import clamp_workers
    from .batch import recover_folder
    from .rig import load_rig
    from .tracking import RecoverConfig

    # everything that can be refused is refused before the run: nothing is replaced without --force
    _check_frame_args(args, "recover")
    _check_init(args.init)
    rig = load_rig(args.rig)
    from .codecheck import code_window_warnings

    for w in code_window_warnings(rig, "full" if args.full_frame else "quarter"):
        print(f"gridvision: warning: {w}", file=sys.stderr)
    gio.check_output_file(args.out, force=args.force)
    fs = _frame_source(args, rig)
    n = len(fs.frames)
    engine = _engine(args, n, "recover")
    workers = clamp_workers(args.workers or 1, n)
    if engine is None and args.workers and workers < args.workers:
        print(f"gridvision: --workers {args.workers} clamped to {workers} (usable CPUs, {n} frames)",
              file=sys.stderr)
    cfg = RecoverConfig(window="full" if args.full_frame else "quarter", solver=args.solver)
    try:
        # keep=False: the rows go to the CSV as the chunks come; memory does not grow with the recording
        s, _ = recover_folder(fs.root, rig, args.out, init=args.init, start_at_rest=args.start_at_rest,
                              config=cfg, workers=workers, progress=not args.no_progress, frame_rate_hz=args.fps,
                              frames=fs, engine=engine, keep=False)
    finally:
        if engine is not None:
            engine.close()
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

    from .bench import SUITES, rig_as_run, run_bench
    from .io import check_output_dir, staged_directory
    from .report import case_table, write_report
    from .rig import load_rig

    # the rig as given, or with the named noise preset: the report prints the rig that ran
    rig = rig_as_run(load_rig(args.rig), args.noise_preset)
    suites = tuple(args.suite) if args.suite else SUITES
    bad = [s for s in suites if s not in SUITES]
    if bad:
        raise ValueError(f"unknown suite {bad[0]!r} (suites: {', '.join(SUITES)})")
    t0 = time.perf_counter()
    check_output_dir(args.out, force=args.force)       # refused before any bar is drawn
    bar = None
    from .cluster import resolve

    # on a cluster the suites run side by side: one line, then Dask's bar over the suites' tasks
    items = 0 if args.quick else len(suites)
    if args.no_progress or resolve(args.scheduler, args.workers, items, "bench") != "none":
        def say(s):
            print(f"suite {s} ...", file=sys.stderr, flush=True)
    else:
        from tqdm import tqdm

        # one bar over the suites; each case draws its own transient bar below it
        bar = tqdm(total=len(suites), desc="bench", unit="suite", file=sys.stderr, dynamic_ncols=True, disable=None)

        def say(s):
            if bar.disable:                               # not a terminal: a line per suite
                print(f"suite {s} ...", file=sys.stderr, flush=True)
                return
            if bar.desc.startswith("bench: "):
                bar.update(1)
            bar.set_description(f"bench: {s}")
    with staged_directory(args.out, force=args.force) as tmp:
        try:
            engine = _engine(args, items, "bench")
            if engine is not None:
                from .cluster import bench_on

                with engine:
                    result = bench_on(engine, rig, suites, quick=args.quick, progress=say)
            else:
                result = run_bench(rig, suites, quick=args.quick, progress=say, case_progress=not args.no_progress)
            if bar is not None:
                bar.update(bar.total - bar.n)
        finally:
            if bar is not None:
                bar.close()
        command = " ".join(shlex.quote(a) for a in ["gridvision", *args.argv])
        data = write_report(result, rig, tmp, command, time.perf_counter() - t0)
    print("\n".join(case_table(result["cases"])))
    print(f"\nreport: {Path(args.out) / 'report.md'} (peak memory {data['peak_memory_mb']:.0f} MB, "
          f"{data['seconds']:.1f} s)")
    return 0


def _cmd_sweep(args) -> int:
    from .cluster import InProcess
    from .sweep import load_sweep, run_sweep

    spec = load_sweep(args.sweep)
    engine = _engine(args, spec.point_count(), "sweep") or InProcess(progress=not args.no_progress)
    with engine:
        s = run_sweep(spec, args.out, engine, force=args.force)
    print(f"sweep {spec.name}: {_plural(s.points, 'point')}: {s.ran} run now, {s.skipped} finished before, "
          f"{s.invalid} invalid, {s.failed} failed; Pareto front {_plural(s.front, 'point')}; "
          f"report: {s.report} ({s.seconds:.1f} s)")
    if s.failed:
        print(f"gridvision: {_plural(s.failed, 'point')} failed (first: {s.first_failure}); run the same command "
              f"again to retry them", file=sys.stderr)
        return EXIT_TOO_FEW_OK
    if s.points and s.invalid == s.points:
        print(f"gridvision: every point is invalid (first: {s.first_invalid})", file=sys.stderr)
        return EXIT_ERROR
    return EXIT_OK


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
            if not args.no_progress:
                print(f"rendering {len(traj)} frames of the two 16 x 16 sensors ...", file=sys.stderr, flush=True)
            frames = ms.sensor_frames(spec, m, traj.R_stator_from_rotor)
            counts = ms.counts_from_images(spec, m, frames, traj.t_s, progress=not args.no_progress)
            bar = None
            if not args.no_progress:
                from tqdm import tqdm

                bar = tqdm(total=2 * len(frames), desc="writing S1/, S2/", unit="frame", file=sys.stderr,
                           disable=None)
            for k in range(2):
                (tmp / f"S{k + 1}").mkdir()
                lo, hi = frames[:, k].min(), frames[:, k].max()
                for i in range(len(frames)):
                    if bar is not None:
                        bar.update(1)
                    gio.write_frame(tmp / f"S{k + 1}" / f"{i:06d}.png",
                                    np.rint((frames[i, k] - lo) / (hi - lo) * 255).astype(np.uint8))
            if bar is not None:
                bar.close()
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

    if args.missed_low > args.missed_high:
        raise ValueError(f"--missed-low {args.missed_low:g} is above --missed-high {args.missed_high:g} (counts; "
                         f"the missed counts are uniform in [--missed-low, --missed-high])")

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


def _cmd_inspect(args) -> int:
    from . import io as gio
    from .batch import folder_frames, start_state
    from .overlay import read_poses, select_frames, write_inspection
    from .rig import load_rig
    from .tracking import RecoverConfig, Tracker

    # everything that can be refused is refused before the run: nothing is replaced without --force
    _check_frame_args(args, "inspect")
    _check_init(args.init)
    rig = load_rig(args.rig)
    gio.check_output_dir(args.out, force=args.force)
    fs = _frame_source(args, rig)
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
    s, _ = write_inspection(rig, frames, args.out, draw=draw, tracker=tracker, each=args.init == "each",
                            poses=poses, force=args.force, scale=args.scale, video_fps=args.video_fps,
                            progress=not args.no_progress, total=total,
                            poses_name=Path(args.poses).name if args.poses else "poses.csv")
    if s.note:
        print(f"gridvision: {s.note}", file=sys.stderr)
    print(f"wrote {_plural(s.frames, 'frame')} x {_plural(len(rig.cameras), 'sensor')} to {s.out_dir} ("
          + ", ".join(f"{v} {k}" for k, v in s.counts.items()) + "): <sensor>/<frame>.png, contact_sheet.png"
          + (f", {s.video.name}" if s.video else "") + f" in {s.seconds:.2f} s")
    return EXIT_OK


def _floats(text: str, n: int, flag: str) -> list[float]:
    """``n`` comma-separated finite numbers, or a ValueError naming ``flag``."""
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise ValueError(f"{flag} {text!r}: expected {n} finite numbers separated by commas")
    return v


def _cmd_motor_export(args) -> int:
    import json

    from . import io as gio
    from .motor import load_motor, motor_to_json_dict

    motor = load_motor(args.motor)
    out = gio.check_output_file(args.out, force=args.force)
    out.parent.mkdir(parents=True, exist_ok=True)
    gio.atomic_write_text(out, json.dumps(motor_to_json_dict(motor), indent=1) + "\n")
    print(f"wrote {out}: motor {motor.name!r}, {motor.n_stator} stator poles, {motor.n_rotor} rotor poles")
    return EXIT_OK


def _cmd_motor_allocate(args) -> int:
    import json

    from . import conventions as cv
    from ._config import check_quaternions
    from .motor import allocate, load_motor

    q = _floats(args.orientation, 4, "--orientation")
    check_quaternions([q], lambda i: f"--orientation {args.orientation!r}")
    T = _floats(args.torque, 3, "--torque")
    motor = load_motor(args.motor)
    R = cv.matrix_from_quat_wxyz(q)
    a = allocate(motor, R, T, method=args.method, clamp=args.clamp)
    print(json.dumps({
        "motor": motor.name, "method": a.method, "clamp": args.clamp,
        "orientation_wxyz": list(cv.quat_wxyz_from_matrix(R)),
        "requested_torque_Nm": list(a.requested_Nm), "currents_At": list(a.currents),
        "torque_Nm": list(a.torque_Nm), "energy_At2": a.energy, "torque_error_Nm": a.torque_error_Nm,
        "current_limit_At": motor.current_limit_At, "clamped": a.clamped, "ok": a.ok, "reason": a.reason,
        "frames": "torques on the rotor in the stator frame; currents in the order of motor export's "
                  "stator_poles_stator_frame"}, indent=1))
    if not a.ok:
        print(f"gridvision: no currents for this torque ({a.reason})", file=sys.stderr)
        return EXIT_TOO_FEW_OK
    return EXIT_OK


def _cmd_motor_simulate(args) -> int:
    import dataclasses

    import numpy as np

    from . import io as gio
    from . import motorsim as ms
    from ._config import from_mapping, to_mapping
    from .motor import load_motor, shaft_inclination_rad
    from .rig import load_rig, with_sensor_noise

    # everything that can be refused is refused before the run: nothing is replaced without --force
    gio.check_output_dir(args.out, force=args.force)
    motor = load_motor(args.motor)
    rig = load_rig(args.rig)
    if args.sensor_noise:
        rig = with_sensor_noise(rig)
    ref = ms.load_reference(args.trajectory)
    duration = ref.duration_s if args.duration_s is None else args.duration_s
    if not duration > 0:
        raise ValueError(f"--trajectory {args.trajectory}: no motion to follow (duration {duration:g} s)")
    feedbacks = {"both": ("truth", "encoder"), "all": ms.FEEDBACKS}.get(args.feedback, (args.feedback,))
    # the options go through the same range checks as a file's keys would
    cfg = ms.SimConfig(feedback=feedbacks[-1])
    cfg = from_mapping(ms.SimConfig, {**to_mapping(cfg), **{k: v for k, v in {
        "control_rate_hz": args.control_rate_hz, "natural_frequency_rad_s": args.natural_frequency_rad_s,
        "window": args.window, "frame_rate_hz": args.frame_rate_hz, "latency_frames": args.latency_frames,
        "prediction": args.prediction, "allocation": args.allocation}.items() if v is not None}},
        "command line", "motor simulate")
    if "encoder" in feedbacks or "delayed" in feedbacks:
        w = ms.readout_window(rig, cfg.window)
        fps = ms.encoder_frame_rate_hz(rig, w)
        if cfg.frame_rate_hz > fps * (1 + 1e-9):
            raise ValueError(f"--frame-rate-hz {cfg.frame_rate_hz:g}: the readout of window {w} allows at most "
                             f"{fps:.1f} Hz (gridvision.readout)")
    t = np.arange(0.0, duration + 1e-12, 1.0 / cfg.control_rate_hz)
    inc = np.rad2deg(shaft_inclination_rad(ms.reference_table(ref, t)[0]))
    if inc.max() > motor.cone_half_angle_deg + 1e-9:
        i = int(np.argmax(inc > motor.cone_half_angle_deg + 1e-9))
        raise ValueError(f"--trajectory {args.trajectory}: at t = {t[i]:.3f} s the shaft is {inc[i]:.1f} deg from +X, "
                         f"outside the feasible cone of motor {motor.name!r} ({motor.cone_half_angle_deg:g} deg)")
    plant = ms.RotorPlant.from_motor(motor)
    results = {}
    for fb in feedbacks:
        c = dataclasses.replace(cfg, feedback=fb)
        results[fb] = ms.simulate(plant, ms.motor_actuator(motor, c.allocation), ref, rig, c, duration_s=duration,
                                  progress=not args.no_progress)
    command = " ".join(shlex.quote(a) for a in ["gridvision", *args.argv])
    with gio.staged_directory(args.out, force=args.force) as tmp:
        ms.write_outputs(results, tmp, extra={"command": command, "motor": motor.name, "rig": rig.name,
                                              "trajectory": args.trajectory, "config": to_mapping(cfg)})
    for fb, r in results.items():
        s = r.summary()
        line = (f"{fb:8s} tracking error RMS {s['tracking_error_rms_deg']:.3g} deg, max "
                f"{s['tracking_error_max_deg']:.3g} deg; energy {s['energy_integral_A2_s']:.4g} A-turns^2 s, "
                f"peak current {s['current_peak_A']:.0f} A-turns, clamped {100 * s['clamped_fraction']:.1f} % of ticks")
        if s["frames"]:
            line += (f"; {s['frame_counts']['ok']} of {s['frames']} frames ok at {r.frame_rate_hz:.0f} fps, latency "
                     f"{1e3 * r.latency_s:.2f} ms")
        print(line)
    print(f"wrote {Path(args.out)} (states, currents, frames CSV; summary.json; tracking_error.png, currents.png, "
          f"energy.png)")
    enc = results.get("encoder")
    if enc is not None and not np.any(enc.frame_status == "ok"):
        print(f"gridvision: no encoder frame was ok; see {Path(args.out) / 'frames_encoder.csv'}", file=sys.stderr)
        return EXIT_TOO_FEW_OK
    return EXIT_OK


def _cmd_calibrate(args) -> int:
    import shlex

    from . import io as gio
    from .batch import folder_frames
    from .calibrate import PARAMETERS, calibrate
    from .rig import load_rig, rig_to_toml

    _check_frame_args(args, "calibrate")
    fix = tuple(f.strip() for f in args.fix.split(",") if f.strip()) if args.fix else ()
    bad = [f for f in fix if f not in PARAMETERS]
    if bad:
        raise ValueError(f"--fix {bad[0]!r}: not a parameter (parameters: {', '.join(PARAMETERS)})")
    home = None
    if args.home is not None:
        import numpy as np

        from ._config import check_quaternions
        from .conventions import matrix_from_quat_wxyz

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
    fs = _frame_source(args, nominal)
    n = len(fs.frames)

    def bar(stage):
        if args.no_progress:
            return None
        from tqdm import tqdm

        t = tqdm(total=n, desc=f"calibrate: {stage}", unit="frame", file=sys.stderr, leave=False,
                 disable=None)      # drawn on a terminal only, never into a log file

        def step(i):
            t.update(1)
            if i + 1 >= n:
                t.close()
        return step

    cal = calibrate(nominal, lambda: folder_frames(nominal, fs), home=home,
                    fix=fix if args.fix is not None else ("k3",), passes=args.passes, progress_factory=bar)
    import dataclasses

    rig = dataclasses.replace(cal.rig, name=f"{nominal.name}-calibrated")
    header = (f"# calibrated by gridvision calibrate from {args.dir or 'the --sensor sources'} ({len(cal.frame_ids)} "
              f"frames; residual {cal.residual_px['before']:.4f} -> {cal.residual_px['after']:.4f} px)\n"
              f"# stator frame: {cal.gauge}\n")
    gio.atomic_write_text(out, header + rig_to_toml(rig))
    print(f"wrote {out}: residual RMS {cal.residual_px['before']:.4f} px (nominal) -> "
          f"{cal.residual_px['after']:.4f} px (calibrated) over {len(cal.frame_ids)} frames")
    if args.report:
        from .calreport import write_report

        cmd = "gridvision " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else ""
        write_report(cal, nominal, args.report, force=args.force, command=cmd)
        print(f"wrote {args.report}/report.md")
    for w in cal.warnings:
        print(f"gridvision: warning: {w}", file=sys.stderr)
    return EXIT_OK


def _cmd_compare(args) -> int:
    from . import compare as cm
    from . import io as gio

    # everything that can be refused is refused before the work: nothing is replaced without --force
    for flag, path in (("--out", args.out), ("--json", args.json)):
        if path:
            gio.check_output_file(path, force=args.force, flag=flag)
    if args.plot:
        gio.check_output_dir(args.plot, force=args.force)
    res = cm.compare_files(args.poses, args.truth, modulo_spin=args.modulo_spin)
    print("\n".join(cm.summary_lines(res)))
    for path, text in ((args.out, cm.errors_csv_text(res) if args.out else ""),
                       (args.json, cm.summary_json(res) if args.json else "")):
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
        print(f"gridvision: no pose of {args.poses} could be compared (no orientation, or none within the truth's "
              f"time span)", file=sys.stderr)
        return EXIT_TOO_FEW_OK
    return EXIT_OK


def _cmd_demo(args) -> int:
    from . import demo

    return demo.run(Path(args.out), force=args.force)


def _cmd_warmup(args) -> int:
    from .warmup import cache_dir, warm_up

    print(f"gridvision warmup: compiling the numba kernels of tracking, rendering and the motor "
          f"(cache: {cache_dir()}) ...", file=sys.stderr)
    print(f"gridvision warmup: done in {warm_up():.1f} s; later commands load the compiled kernels", file=sys.stderr)
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gridvision", description=DESCRIPTION, epilog=EPILOG)
    from . import __version__

    p.add_argument("--version", action="version", version=f"gridvision {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a synthetic dataset (frames + truth)")
    r.add_argument("--rig", default="patent-dual",
                   help="rig TOML file or preset (patent-dual, patent-single); default patent-dual")
    r.add_argument("--trajectory", default="demo",
                   help="trajectory: a TOML file with a [trajectory] table, a CSV (t_s in s and one set of "
                        "orientation columns, rows used as they are), or a built-in: demo (the default: the "
                        "paper's Table 2 motion XY, 70 frames at 30 fps, 2.3 s), table2 (all six groups, 30 fps), "
                        "random-cone (100 random orientations), spin (90 deg/s for 4 s, 30 fps), hand (6 s of a "
                        "ball turned by hand, 50 fps)")
    r.add_argument("--out", required=True,
                   help="output folder (there is no default; an existing non-empty one only with --force)")
    r.add_argument("--fps", type=_finite_positive, default=None,
                   help="resample the trajectory to this frame rate (Hz, > 0; slerp between its samples); "
                        "default: the trajectory's own rate (a CSV's rows as they are)")
    r.add_argument("--backend", choices=("exact", "pyrender"), default="exact",
                   help="renderer: exact (default; analytic sphere, the accuracy reference, CPU) or pyrender "
                        "(textured mesh through OpenGL: OSMesa offscreen or EGL)")
    r.add_argument("--window", action="append", metavar="[SENSOR=]n-m:j-k",
                   help="readout window rows n..m, columns j..k (inclusive, px); without SENSOR= every sensor; "
                        "repeat per sensor (default: the full sensor)")
    r.add_argument("--workers", type=_workers, default=None,
                   help="processes (at most the usable CPUs and one per 16 frames): with --scheduler none a process "
                        "pool, with local the Dask workers; default 1 in this process, or one per usable CPU when "
                        "--scheduler auto starts a cluster (from 2,000 frames)")
    r.add_argument("--scheduler", type=_scheduler, default="auto", help=_SCHEDULER_HELP)
    r.add_argument("--force", action="store_true", help="replace an existing output folder")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_render)

    ca = sub.add_parser("calibrate", help="calibrate a rig (intrinsics, distortion, mounting) from a hand-turned "
                                          "recording", epilog=EPILOG)
    _add_frame_source_args(ca, "folder of the recording (the ball turned by hand; poses unknown; a few hundred frames)")
    ca.add_argument("--rig", required=True, help="the nominal rig: TOML file or preset (the starting point, and the "
                                                 "priors: docs/params.md)")
    ca.add_argument("--out", required=True, help="calibrated rig TOML to write (a normal rig file for recover; an "
                                                 "existing file only with --force)")
    ca.add_argument("--report", default=None, metavar="DIR",
                    help="write a report folder: parameters with 1-sigma, residual maps per sensor, pose-cone "
                         "coverage, warnings (an existing non-empty one only with --force)")
    ca.add_argument("--home", default=None, metavar="w,x,y,z",
                    help="the first frame's pose (quaternion of R_stator_from_rotor, e.g. 1,0,0,0 for the rest pose): "
                         "fixes the stator frame; without it the sensors' mean mounting rotation is held at zero "
                         "and the stator frame is the nominal one up to that unknown constant rotation")
    ca.add_argument("--fix", default=None, metavar="P1,P2",
                    help="parameters held at their nominal values, from rot_x rot_y rot_z off_x off_y off_z fx fy cx "
                         "cy k1 k2 p1 p2 k3 (default k3; give '' to adjust all)")
    ca.add_argument("--passes", type=int, choices=(1, 2, 3), default=2,
                    help="associate-adjust rounds (default 2: the second measures with the first's rig)")
    ca.add_argument("--force", action="store_true", help="replace an existing output TOML or report folder")
    ca.add_argument("--no-progress", action="store_true", help="no progress bars")
    ca.set_defaults(func=_cmd_calibrate)

    rc = sub.add_parser("recover", help="recover orientations from a folder of frames", epilog=EPILOG)
    _add_frame_source_args(rc, "folder of frames (the render layout, or any camera's)")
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
    rc.add_argument("--solver", choices=("lsq", "patent"), default="lsq",
                    help="pose solver: lsq (default; least squares over every measured line point) or patent "
                         "(the patent's element tracking and closed forms, no least squares)")
    rc.add_argument("--full-frame", action="store_true",
                    help="read whole frames instead of the quarter window around the prediction (default: "
                         "the quarter window)")
    rc.add_argument("--workers", type=_workers, default=None,
                    help="processes (at most the usable CPUs and the frames): the frames are cut into contiguous "
                         "chunks, each after the first acquired and stitched onto the previous one; with --scheduler "
                         "none a process pool, with local the Dask workers (chunks of 2,000 frames); default 1 in "
                         "this process, or one per usable CPU when --scheduler auto starts a cluster (from 5,000 "
                         "frames)")
    rc.add_argument("--scheduler", type=_scheduler, default="auto", help=_SCHEDULER_HELP)
    rc.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    rc.set_defaults(func=_cmd_recover)

    ins = sub.add_parser("inspect", epilog=EPILOG,
                         help="draw what recovery sees on every frame: readout window, predicted and fitted "
                              "grid, measured line points, nodes (k,j), grid element, status and reason")
    _add_frame_source_args(ins, "folder of frames (the render layout, or any camera's)")
    ins.add_argument("--rig", required=True, help="rig TOML file or preset describing the sensors")
    ins.add_argument("--out", required=True, help="folder for <sensor>/<frame>.png, contact_sheet.png, "
                                                  "inspect.mp4 (an existing non-empty one only with --force)")
    ins.add_argument("--poses", default=None, metavar="POSES.csv",
                     help="draw the poses of this CSV (gridvision recover's output) instead of recovering")
    ins.add_argument("--init", default="absolute",
                     help="without --poses: the start, as for recover (truth, absolute, each, w,x,y,z; "
                          "default absolute)")
    ins.add_argument("--start-at-rest", action="store_true", help="as for recover")
    ins.add_argument("--solver", choices=("lsq", "patent"), default="lsq",
                     help="as for recover: lsq (default) or patent")
    ins.add_argument("--full-frame", action="store_true", help="as for recover")
    ins.add_argument("--frames", default=None, metavar="A:B",
                     help="draw frames A to B (frame numbers, inclusive; either may be left out); recovery "
                          "still tracks every frame from the first")
    ins.add_argument("--every", type=_workers, default=1, metavar="N",
                     help="draw every N-th selected frame (default 1: all)")
    ins.add_argument("--scale", type=_argument(int, lambda v: 1 <= v <= 16, "a whole number 1..16"), default=4,
                     help="upscaling of the images (nearest neighbour; default 4)")
    ins.add_argument("--video-fps", type=_finite_positive, default=10.0,
                     help="frame rate of inspect.mp4 (Hz, default 10)")
    ins.add_argument("--force", action="store_true", help="replace an existing output folder when the run completes")
    ins.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    ins.set_defaults(func=_cmd_inspect)

    b = sub.add_parser("bench", help="accuracy and speed benchmark of a sensor design")
    b.add_argument("--rig", default="patent-dual", help="rig TOML file or preset (default patent-dual)")
    b.add_argument("--suite", action="append", metavar="NAME",
                   help="table2, random, noise, spacing, window, sensors, solver, fusion, integrity, motor "
                        "(repeat; default all)")
    b.add_argument("--quick", action="store_true", help="small cases: under a minute on one core")
    b.add_argument("--noise-preset", choices=("as-given", "realistic"), default="as-given",
                   help="as-given (default): the rig's own [noise] and [blur]; realistic: replace them with 2 DN "
                        "read noise and 0.7 px defocus (the README's figures); the report prints the rig as run")
    b.add_argument("--out", required=True, help="report folder (an existing non-empty one only with --force)")
    b.add_argument("--force", action="store_true", help="replace an existing report folder when the run completes")
    b.add_argument("--no-progress", action="store_true",
                   help="no progress bars on stderr (one line per suite instead)")
    b.add_argument("--workers", type=_workers, default=None,
                   help="Dask workers of --scheduler local (default one per usable CPU); 1 runs in this process")
    b.add_argument("--scheduler", type=_scheduler, default="auto",
                   help=_SCHEDULER_HELP + "; a cluster runs one task per suite (auto: without --quick, 2 suites or "
                                          "more)")
    b.set_defaults(func=_cmd_bench)

    sw = sub.add_parser("sweep", help="design-space study: rig parameters over a grid or a random sample, each "
                                      "point through bench cases on a Dask cluster; Parquet results and a report "
                                      "with the Pareto front of accuracy, lock speed and readout frame rate",
                        epilog="exit status: 0 every point finished (done or invalid); 2 bad input; 3 some points "
                               "failed (rerun to retry them: finished points are kept and not run again); "
                               "130 interrupted (finished points are kept)")
    sw.add_argument("sweep", metavar="SWEEP.toml", help="the study: [sweep] settings and [parameters] "
                                                        "(README 'Design sweeps')")
    sw.add_argument("--out", required=True,
                    help="folder: points/<hash>.parquet per finished point, results.parquet, report.md, "
                         "pareto.png; an existing sweep folder is resumed, any other non-empty one only with --force")
    sw.add_argument("--force", action="store_true", help="start over: remove what the folder holds first")
    sw.add_argument("--workers", type=_workers, default=None,
                    help="Dask workers of --scheduler local (default one per usable CPU)")
    sw.add_argument("--scheduler", type=_scheduler, default="auto",
                    help=_SCHEDULER_HELP + "; none runs the points one after another in this process")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    sw.set_defaults(func=_cmd_sweep)

    inc = sub.add_parser("incremental", help="the paper's dual optical-sensor incremental encoder")
    isub = inc.add_subparsers(dest="inc_command", required=True)
    si = isub.add_parser("simulate", help="counts (and sensor images) for a trajectory")
    si.add_argument("--rig", default="paper-prototype",
                    help="TOML file with an [incremental] table (docs/params.md), or paper-prototype (the "
                         "default: the paper's Table 1, R = 75 mm, 1,500 fps)")
    si.add_argument("--trajectory", default="table2",
                    help="a built-in (demo, table2, random-cone, spin), a TOML file or a CSV, as for "
                         "gridvision render (default table2); resampled at the sensor frame rate")
    si.add_argument("--out", required=True, help="folder for counts.csv, truth.csv, incremental.toml "
                                                 "(an existing non-empty one only with --force)")
    si.add_argument("--images", action="store_true",
                    help="render the 16 x 16 sensor images (written to S1/, S2/) and take the counts from image "
                         "registration (Lucas-Kanade) instead of the kinematic count model (slow: about 30 s "
                         "for the default table2)")
    si.add_argument("--force", action="store_true", help="replace an existing folder")
    si.add_argument("--no-progress", action="store_true", help="no progress bars on stderr (--images)")
    si.set_defaults(func=_cmd_inc_simulate)
    ri = isub.add_parser("recover", help="orientations from a counts CSV, one per computer cycle")
    ri.add_argument("counts", help="counts CSV: t_s (s) and x1, y1, x2, y2 (whole counts per sensor frame), "
                                   "columns by header name")
    ri.add_argument("--out", required=True, help="poses CSV to write (an existing file only with --force)")
    ri.add_argument("--force", action="store_true", help="replace an existing poses CSV")
    ri.add_argument("--rig", default=None,
                    help="TOML file with an [incremental] table, or paper-prototype (default: incremental.toml "
                         "beside the counts, else the paper's Table 1)")
    ri.add_argument("--mode", choices=("so3", "paper"), default="so3",
                    help="so3 (default): compose each cycle's rotation on SO(3), so the error is the counts' "
                         "quantisation and noise whatever the path; paper: add the angle increments as the "
                         "paper does (eq. 10, 13), right only for one axis at a time from rest: on combined "
                         "motion it drifts even with perfect counts")
    ri.set_defaults(func=_cmd_inc_recover)
    pi = isub.add_parser("paper", help="the paper's Table 2 through the simulated prototype in both modes "
                                       "and paths, its Fig. 8 experiment, a drift study")
    pi.add_argument("--rig", default="paper-prototype",
                    help="TOML file with an [incremental] table, or paper-prototype (the default: the paper's "
                         "Table 1)")
    pi.add_argument("--missed-low", type=float, default=0.0, metavar="COUNTS",
                    help="lower end of the missed counts (in counts, -100 .. 100 and at most --missed-high; "
                         "default 0) added "
                         "to every readout of every computer cycle in the Table 2 runs: uniform in "
                         "[--missed-low, --missed-high] counts (default 0, 0: quantisation only); the Fig. 8 "
                         "experiment always uses the paper's (-4, 0) on one calculation")
    pi.add_argument("--missed-high", type=float, default=0.0, metavar="COUNTS",
                    help="upper end of the missed counts (in counts, -100 .. 100; default 0); see --missed-low")
    pi.add_argument("--axis-offset-mm", type=float, default=0.0,
                    help="sensor 2's optical axis passes this far from the centre, along Y (mm, default 0)")
    pi.add_argument("--out", required=True, help="report folder (an existing non-empty one only with --force)")
    pi.add_argument("--force", action="store_true", help="replace an existing report folder")
    pi.set_defaults(func=_cmd_inc_paper)

    mot = sub.add_parser("motor", help="the patent's VR spherical motor: model export, current allocation, "
                                       "closed-loop simulation")
    msub = mot.add_subparsers(dest="motor_command", required=True)
    me = msub.add_parser("export", help="write the motor model as JSON (pole vectors, radius, permeance table "
                                        "phi / P / dP/dphi, U_max, inertia) for outside checking")
    me.add_argument("--motor", default="dodeca-cube",
                    help="motor TOML file or preset (dodeca-cube, dodeca-octa); default dodeca-cube")
    me.add_argument("--out", required=True, help="JSON file to write (an existing file only with --force)")
    me.add_argument("--force", action="store_true", help="replace an existing file")
    me.set_defaults(func=_cmd_motor_export)
    ma = msub.add_parser("allocate", help="stator currents for a torque at an orientation, printed as JSON "
                                          "(exit 3 when the method finds none)")
    ma.add_argument("--motor", default="dodeca-cube",
                    help="motor TOML file or preset (dodeca-cube, dodeca-octa); default dodeca-cube")
    ma.add_argument("--orientation", default="1,0,0,0", metavar="W,X,Y,Z",
                    help="quaternion of R_stator_from_rotor, scalar first (default 1,0,0,0: the rest pose; "
                         "--orientation=-0.5,... for a leading minus)")
    ma.add_argument("--torque", required=True, metavar="TX,TY,TZ",
                    help="torque on the rotor, stator frame, N m (write --torque=-0.1,0,0 for a leading minus)")
    ma.add_argument("--method", choices=("patent", "reference"), default="patent",
                    help="patent (default): FIG. 10 as re-derived (docs/motor.md); reference: SLSQP minimum "
                         "energy")
    ma.add_argument("--clamp", choices=("clip", "scale"), default="clip",
                    help="the U_max step: clip each current (FIG. 10 blocks 296-298, default) or scale all")
    ma.set_defaults(func=_cmd_motor_allocate)
    ms_ = msub.add_parser("simulate", help="closed loop: computed-torque control of the motor fed by the true state "
                                           "and/or the grid encoder (frames rendered and tracked in the loop)")
    ms_.add_argument("--motor", default="dodeca-cube", help="motor TOML file or preset (default dodeca-cube)")
    ms_.add_argument("--rig", default="patent-dual", help="encoder rig TOML file or preset (default patent-dual)")
    ms_.add_argument("--sensor-noise", action="store_true",
                     help="add realistic sensor noise to the rig (2 DN read noise, 0.7 px defocus)")
    ms_.add_argument("--trajectory", default="table2-short",
                     help="reference motion: table2-short (default; the paper's XYz group, 2.6 s), slew, spin-up, or "
                          "anything gridvision render takes (built-in name, TOML, CSV) through a rotation spline")
    ms_.add_argument("--feedback", choices=("truth", "encoder", "delayed", "both", "all"), default="both",
                     help="truth: the true state every tick; encoder: rendered frames tracked in the loop; delayed: "
                          "the true pose with the encoder's timing; both (default): truth and encoder; all: the three")
    ms_.add_argument("--duration-s", type=_finite_positive, default=None,
                     help="simulated time (s; default the whole motion)")
    ms_.add_argument("--control-rate-hz", type=_finite_positive, default=None, help="controller ticks (default 1000)")
    ms_.add_argument("--natural-frequency-rad-s", type=_finite_positive, default=None,
                     help="wn of the tracking error dynamics (default 30; Kp = wn^2, Kd = 2 wn)")
    ms_.add_argument("--window", default=None,
                     help="readout window of every sensor: quarter (default, centred), full or n-m:j-k")
    ms_.add_argument("--frame-rate-hz", type=_finite_positive, default=None,
                     help="encoder frame rate (default: the readout model's rate for the window, 482 fps quarter)")
    ms_.add_argument("--latency-frames", type=float, default=None,
                     help="frame k's pose reaches the controller this many frame periods after its exposure "
                          "(default 1: computed while frame k+1 integrates, patent FIG. 8)")
    ms_.add_argument("--prediction", choices=("model", "hold"), default=None,
                     help="model (default): carry the last ok pose over the latency with the rotor model; hold: use "
                          "it as it is")
    ms_.add_argument("--allocation", choices=("patent", "reference", "newton"), default=None,
                     help="current allocation: patent (default; FIG. 10, with a Newton fallback where it finds no "
                          "currents), reference (scipy, slow), newton (least-energy conditions by Newton from the last "
                          "currents: smooth currents)")
    ms_.add_argument("--out", required=True,
                     help="folder for the results (an existing non-empty one only with --force)")
    ms_.add_argument("--force", action="store_true", help="replace an existing folder when the run completes")
    ms_.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    ms_.set_defaults(func=_cmd_motor_simulate)

    pat = sub.add_parser("pattern", help="the grid pattern")
    psub = pat.add_subparsers(dest="pattern_command", required=True)
    e = psub.add_parser("export", help="write the printable pattern: an sRGB, DPI-tagged equirectangular texture, "
                                       "gore sheets to cut and wrap onto the ball, a textured ball (GLB, OBJ) and "
                                       "the grid definition")
    e.add_argument("--rig", default="patent-dual",
                   help="rig TOML file or preset whose grid and ball radius are printed (default patent-dual)")
    e.add_argument("--out", default=None, help="folder (default patterns/<rig name>); an existing non-empty one "
                                               "only with --force")
    e.add_argument("--dpi", type=float, default=600.0,
                   help="print resolution of every PNG, dots per inch (10 .. 10000, default 600); the texture is "
                        "2 pi R wide at this DPI")
    e.add_argument("--gores", type=int, default=12, help="gores around the shaft (3 .. 360, default 12)")
    e.add_argument("--paper", choices=("a4", "a3", "letter"), default="a4",
                   help="paper of the gore sheets (default a4; 10 mm margins; portrait or landscape, whichever "
                        "needs fewer sheets)")
    e.add_argument("--deg-per-px", type=_finite_positive, default=None,
                   help="texture resolution in degrees per pixel instead of --dpi (its DPI tag then makes the "
                        "width 2 pi R); the gore sheets keep --dpi")
    e.add_argument("--force", action="store_true",
                   help="replace an existing non-empty output folder (when the export completes)")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.set_defaults(func=_cmd_pattern_export)

    cp = sub.add_parser("compare", epilog=EPILOG,
                        help="errors of a poses file against a truth, aligned by time (per DOF, total, by status)",
                        description="Time-aligned errors of any pose file against a truth: the grid encoder's "
                                    "poses CSV (gridvision recover), the incremental encoder's (gridvision "
                                    "incremental recover), a fused estimate or a truth.csv, each read by its "
                                    "header. The truth is slerp-interpolated at each pose's t_s. Exit 3 when "
                                    "no pose could be compared.")
    cp.add_argument("poses", metavar="POSES.csv",
                    help="the estimates: t_s (s) and orientation columns (qw,qx,qy,qz | rx_deg,ry_deg,rz_deg | "
                         "A_deg,Phi_deg,Theta_deg,spin_deg | phi_x_deg,phi_y_deg,phi_z_deg; the first complete "
                         "set in that order), with status, protection_deg and spin_ambiguity_deg used when present")
    cp.add_argument("truth", metavar="TRUTH.csv",
                    help="the truth, same columns, an orientation on every row, times strictly increasing")
    cp.add_argument("--out", default=None, metavar="ERRORS.csv",
                    help="write the per-row errors (deg) as CSV (default: none; an existing file only with --force)")
    cp.add_argument("--json", default=None, metavar="SUMMARY.json",
                    help="write the statistics per status (deg) as JSON (default: none; an existing file only "
                         "with --force)")
    cp.add_argument("--plot", default=None, metavar="DIR",
                    help="write errors_over_time.png and error_histogram.png into DIR (default: no plots; an "
                         "existing non-empty DIR only with --force)")
    cp.add_argument("--modulo-spin", action="store_true",
                    help="compare an ambiguous row with spin_ambiguity_deg s > 0 as the nearest of the poses s "
                         "apart about the shaft (default: as it is)")
    cp.add_argument("--force", action="store_true", help="replace existing output files or plot folder")
    cp.set_defaults(func=_cmd_compare)

    d = sub.add_parser("demo", help="small end-to-end demo on built-in defaults")
    d.add_argument("--out", default="renders/demo",
                   help="folder (default renders/demo); one that holds anything but a previous demo "
                        "only with --force")
    d.add_argument("--force", action="store_true", help="write into a folder that is not a previous demo's")
    d.set_defaults(func=_cmd_demo)
    wu = sub.add_parser("warmup", help="compile the numba kernels once (./run's install step does it), so that no "
                                       "later command pays the compile")
    wu.set_defaults(func=_cmd_warmup)
    from ._exitnotes import apply

    return apply(p)       # each command's own exit-status note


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
    except SystemError as exc:      # Ctrl-C inside a compiled kernel (gridvision._interrupt)
        from ._interrupt import interrupted

        if not interrupted(exc):
            raise
        print("gridvision: interrupted; nothing partial was left in place", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
