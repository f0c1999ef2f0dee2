"""The CLI's ``bench`` (accuracy and speed of a design) and ``sweep`` (design-space studies):
:mod:`gridvision.tools`."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from .common import EXIT_ERROR, EXIT_OK, EXIT_TOO_FEW_OK, SCHEDULER_HELP, engine_for, plural, scheduler_arg, workers_arg


def _cmd_bench(args) -> int:
    import time

    from ..io.files import check_output_dir, staged_directory
    from ..rig.spec import load_rig
    from ..tools.bench import SUITES, rig_as_run, run_bench
    from ..tools.report import case_table, write_report

    # the rig as given, or with the named noise preset: the report prints the rig that ran
    rig = rig_as_run(load_rig(args.rig), args.noise_preset)
    suites = tuple(args.suite) if args.suite else SUITES
    bad = [s for s in suites if s not in SUITES]
    if bad:
        raise ValueError(f"unknown suite {bad[0]!r} (suites: {', '.join(SUITES)})")
    t0 = time.perf_counter()
    check_output_dir(args.out, force=args.force)  # refused before any bar is drawn
    bar = None
    from ..tools.cluster import resolve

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
            if bar.disable:  # not a terminal: a line per suite
                print(f"suite {s} ...", file=sys.stderr, flush=True)
                return
            if bar.desc.startswith("bench: "):
                bar.update(1)
            bar.set_description(f"bench: {s}")

    with staged_directory(args.out, force=args.force) as tmp:
        try:
            engine = engine_for(args, items, "bench")
            if engine is not None:
                from ..tools.cluster import bench_on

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
    print(
        f"\nreport: {Path(args.out) / 'report.md'} (peak memory {data['peak_memory_mb']:.0f} MB, "
        f"{data['seconds']:.1f} s)"
    )
    return 0


def _cmd_sweep(args) -> int:
    from ..tools.cluster import InProcess
    from ..tools.sweep import load_sweep, run_sweep

    spec = load_sweep(args.sweep)
    engine = engine_for(args, spec.point_count(), "sweep") or InProcess(progress=not args.no_progress)
    with engine:
        s = run_sweep(spec, args.out, engine, force=args.force)
    print(
        f"sweep {spec.name}: {plural(s.points, 'point')}: {s.ran} run now, {s.skipped} finished before, "
        f"{s.invalid} invalid, {s.failed} failed; Pareto front {plural(s.front, 'point')}; "
        f"report: {s.report} ({s.seconds:.1f} s)"
    )
    if s.failed:
        print(
            f"gridvision: {plural(s.failed, 'point')} failed (first: {s.first_failure}); run the same command "
            f"again to retry them",
            file=sys.stderr,
        )
        return EXIT_TOO_FEW_OK
    if s.points and s.invalid == s.points:
        print(f"gridvision: every point is invalid (first: {s.first_invalid})", file=sys.stderr)
        return EXIT_ERROR
    return EXIT_OK


def register(sub) -> None:
    """Add this module's command(s) to the ``gridvision`` subparsers ``sub``."""
    b = sub.add_parser("bench", help="accuracy and speed benchmark of a sensor design")
    b.add_argument("--rig", default="patent-dual", help="rig TOML file or preset (default patent-dual)")
    b.add_argument(
        "--suite",
        action="append",
        metavar="NAME",
        help="table2, random, noise, spacing, window, sensors, solver, fusion, integrity, motor, limit "
        "(repeat; default all)",
    )
    b.add_argument("--quick", action="store_true", help="small cases: under a minute on one core")
    b.add_argument(
        "--noise-preset",
        choices=("as-given", "realistic"),
        default="as-given",
        help="as-given (default): the rig's own [noise] and [blur]; realistic: replace them with 2 DN "
        "read noise and 0.7 px defocus (the README's figures); the report prints the rig as run",
    )
    b.add_argument("--out", required=True, help="report folder (an existing non-empty one only with --force)")
    b.add_argument("--force", action="store_true", help="replace an existing report folder when the run completes")
    b.add_argument("--no-progress", action="store_true", help="no progress bars on stderr (one line per suite instead)")
    b.add_argument(
        "--workers",
        type=workers_arg,
        default=None,
        help="Dask workers of --scheduler local (default one per usable CPU); 1 runs in this process",
    )
    b.add_argument(
        "--scheduler",
        type=scheduler_arg,
        default="auto",
        help=SCHEDULER_HELP + "; a cluster runs one task per suite (auto: without --quick, 2 suites or more)",
    )
    b.set_defaults(func=_cmd_bench)
    sw = sub.add_parser(
        "sweep",
        help="design-space study: rig parameters over a grid or a random sample, each "
        "point through bench cases on a Dask cluster; Parquet results and a report "
        "with the Pareto front of accuracy, lock speed and readout frame rate",
        epilog="exit status: 0 every point finished (done or invalid); 2 bad input; 3 some points "
        "failed (rerun to retry them: finished points are kept and not run again); "
        "130 interrupted (finished points are kept)",
    )
    sw.add_argument(
        "sweep", metavar="SWEEP.toml", help="the study: [sweep] settings and [parameters] (README 'Design sweeps')"
    )
    sw.add_argument(
        "--out",
        required=True,
        help="folder: points/<hash>.parquet per finished point, results.parquet, report.md, "
        "pareto.png; an existing sweep folder is resumed, any other non-empty one only with --force",
    )
    sw.add_argument("--force", action="store_true", help="start over: remove what the folder holds first")
    sw.add_argument(
        "--workers",
        type=workers_arg,
        default=None,
        help="Dask workers of --scheduler local (default one per usable CPU)",
    )
    sw.add_argument(
        "--scheduler",
        type=scheduler_arg,
        default="auto",
        help=SCHEDULER_HELP + "; none runs the points one after another in this process",
    )
    sw.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    sw.set_defaults(func=_cmd_sweep)
