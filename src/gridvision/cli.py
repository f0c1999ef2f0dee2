"""``gridvision`` command line: a thin shell over the library (heavy imports inside commands)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

__all__ = ["main"]


def _parse_windows(items: list[str], sensor_names: list[str]) -> dict:
    from .rig import Window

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
    print(f"wrote {s.frames} frames x {len(s.sensors)} sensors ({', '.join(s.sensors)}) to "
          f"{s.out_dir} in {s.seconds:.2f} s")
    return 0


def _cmd_pattern_export(args) -> int:
    from .pattern import export_pattern
    from .rig import load_rig

    rig = load_rig(args.rig)
    out = Path(args.out) if args.out else Path("patterns") / rig.name
    paths = export_pattern(rig, out, deg_per_px=args.deg_per_px, force=args.force)
    for p in paths:
        print(f"wrote {p}")
    return 0


def _cmd_recover(args) -> int:
    from .batch import recover_folder
    from .rig import load_rig
    from .tracking import RecoverConfig

    rig = load_rig(args.rig)
    cfg = RecoverConfig(window="full" if args.full_frame else "quarter", solver=args.solver)
    s, _ = recover_folder(args.dir, rig, args.out, init=args.init, config=cfg, workers=args.workers,
                          progress=not args.no_progress, frame_rate_hz=args.fps)
    print(f"wrote {s.out_csv}: {s.frames} frames, " + ", ".join(f"{v} {k}" for k, v in s.counts.items())
          + f" in {s.seconds:.2f} s")
    return 0


def _cmd_bench(args) -> int:
    import time

    from .bench import SUITES, case_table, run_bench, write_report
    from .io import staged_directory
    from .rig import load_rig

    rig = load_rig(args.rig)
    suites = tuple(args.suite) if args.suite else SUITES
    bad = [s for s in suites if s not in SUITES]
    if bad:
        raise ValueError(f"unknown suite {bad[0]!r} (suites: {', '.join(SUITES)})")
    t0 = time.perf_counter()
    with staged_directory(args.out, force=True) as tmp:
        result = run_bench(rig, suites, quick=args.quick,
                           progress=lambda s: print(f"suite {s} ...", file=sys.stderr, flush=True))
        command = " ".join(shlex.quote(a) for a in ["gridvision", *args.argv])
        data = write_report(result, rig, tmp, command, time.perf_counter() - t0)
    print("\n".join(case_table(result["cases"])))
    print(f"\nreport: {Path(args.out) / 'report.md'} (peak memory {data['peak_memory_mb']:.0f} MB, "
          f"{data['seconds']:.1f} s)")
    return 0


def _cmd_demo(args) -> int:
    from . import demo

    return demo.run(Path(args.out), force=True)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gridvision", description=__doc__.split(":")[0])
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
    r.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    r.add_argument("--force", action="store_true", help="replace an existing output folder")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_render)

    rc = sub.add_parser("recover", help="recover orientations from a folder of frames")
    rc.add_argument("dir", help="folder with <sensor>/<frame>.png|tif (the render layout)")
    rc.add_argument("--rig", required=True, help="rig TOML file or preset describing the sensors")
    rc.add_argument("--out", required=True, help="poses CSV to write")
    rc.add_argument("--init", default="absolute",
                    help="start: truth (truth.csv's first frame), absolute (acquire from the "
                         "image; default), or a quaternion w,x,y,z of R_stator_from_rotor")
    rc.add_argument("--solver", choices=("lsq", "patent"), default="lsq")
    rc.add_argument("--full-frame", action="store_true",
                    help="read whole frames instead of the quarter window around the prediction")
    rc.add_argument("--fps", type=float, default=None,
                    help="frame rate when the folder has no truth.csv or dataset.json")
    rc.add_argument("--workers", type=int, default=1)
    rc.add_argument("--no-progress", action="store_true")
    rc.set_defaults(func=_cmd_recover)

    b = sub.add_parser("bench", help="accuracy and speed benchmark of a sensor design")
    b.add_argument("--rig", default="patent-dual", help="rig TOML file or preset (default patent-dual)")
    b.add_argument("--suite", action="append", metavar="NAME",
                   help="table2, random, noise, spacing, window, sensors, solver (repeat; default all)")
    b.add_argument("--quick", action="store_true", help="small cases: under a minute on one core")
    b.add_argument("--out", required=True, help="report folder (replaced when the run completes)")
    b.set_defaults(func=_cmd_bench)

    pat = sub.add_parser("pattern", help="the grid pattern")
    psub = pat.add_subparsers(dest="pattern_command", required=True)
    e = psub.add_parser("export", help="write a printable equirectangular texture and the grid "
                                       "definition")
    e.add_argument("--rig", default="patent-dual")
    e.add_argument("--out", default=None, help="folder (default patterns/<rig name>)")
    e.add_argument("--deg-per-px", type=float, default=0.05,
                   help="texture resolution in degrees per pixel (default 0.05)")
    e.add_argument("--force", action="store_true")
    e.set_defaults(func=_cmd_pattern_export)

    d = sub.add_parser("demo", help="small end-to-end demo on built-in defaults")
    d.add_argument("--out", default="renders/demo")
    d.set_defaults(func=_cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv
    from ._config import ConfigError

    try:
        return args.func(args)
    except (ConfigError, ValueError, FileExistsError, FileNotFoundError) as exc:
        print(f"gridvision: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gridvision: interrupted; nothing partial was left in place", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
