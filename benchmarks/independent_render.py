"""Frames from an independent renderer, tracked (issue 20, goal 3).

    python benchmarks/independent_render.py [--frames 30] [--inclinations 0 20 40] [--samples 16]
        [--fits centroid profile refine] [--exact-samples 4 16] [--out DIR] [--json out.json]

For each shaft inclination, the spin of ``benchmarks/limit.py table`` (patent-dual, sharp and
noiseless: 20 deg/s about the shaft, 100 fps, ``--frames`` + 1 frames;
:func:`gridvision.tools.limitbench.spin_trajectory`) is rendered twice into recording folders:
by the independent ray tracer (:func:`gridvision.tools.raytrace.write_recording`, ``--samples``
per pixel side, point samples) and by gridvision's exact renderer (``gridvision.render``, at each
of ``--exact-samples`` samples per pixel, prefiltered).  Each folder is then recovered by
``gridvision recover DIR --rig patent-dual --init truth`` (quarter window) with each line fit of
``--fits`` (``refine``: ``--refine photometric``, when ``recover`` has it), and the RMS total rotation error of
the ok frames against the folder's truth.csv is printed as a markdown table.  Folders are kept
in ``--out`` (default a temporary folder) and reused when they exist there.
"""

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _onecore  # noqa: F401  (one BLAS/OpenMP thread, set before numpy loads)
import numpy as np

FITS = {
    "centroid": [],
    "profile": ["--line-fit", "profile"],
    "refine": ["--refine", "photometric"],
    "profile+refine": ["--line-fit", "profile", "--refine", "photometric"],
}


def _recover_has_refine() -> bool:
    out = subprocess.run([sys.executable, "-m", "gridvision", "recover", "--help"], capture_output=True, text=True)
    return "--refine" in out.stdout


def _errors(poses_csv: Path, truth_csv: Path) -> dict:
    """ok frames, RMS and max total error and the length of the mean error vector (deg)."""
    from gridvision.core.conventions import rotvec_from_matrix
    from gridvision.io import files as gio
    from gridvision.motion.evaluate import poses_from_csv

    status, R = poses_from_csv(poses_csv)
    _, _, R_true = gio.read_truth(truth_csv)
    ok = status == "ok"
    rv = np.rad2deg(rotvec_from_matrix(R[ok] @ np.swapaxes(R_true[ok], -1, -2))).reshape(-1, 3)
    ang = np.linalg.norm(rv, axis=1)
    return {
        "ok": int(ok.sum()),
        "frames": len(status),
        "rms_deg": float(np.sqrt((ang**2).mean())) if len(ang) else float("nan"),
        "max_deg": float(ang.max()) if len(ang) else float("nan"),
        "mean_err_deg": float(np.linalg.norm(rv.mean(0))) if len(ang) else float("nan"),
    }


def _render(kind: str, spp: int, rig, traj, folder: Path) -> float:
    """Render ``traj`` into ``folder`` (unless it is there) -> seconds (0 when reused)."""
    if (folder / "dataset.json").exists():
        return 0.0
    t0 = time.perf_counter()
    if kind == "raytrace":
        from gridvision.tools.raytrace import write_recording

        write_recording(rig, traj, folder, samples=spp, command=" ".join(sys.argv))
    else:
        from gridvision.render.dataset import render_dataset

        r = dataclasses.replace(rig, render=dataclasses.replace(rig.render, samples_per_pixel=spp))
        render_dataset(r, traj, folder, command=" ".join(sys.argv))
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=30, help="frame intervals per case (frames + 1 frames)")
    ap.add_argument("--inclinations", type=float, nargs="+", default=[0.0, 20.0, 40.0], help="shaft, deg")
    ap.add_argument("--samples", type=int, default=16, help="ray tracer's samples per pixel side")
    ap.add_argument("--exact-samples", type=int, nargs="*", default=[4, 16], help="exact renderer's samples/pixel")
    ap.add_argument(
        "--fits", nargs="+", default=["centroid", "profile", "refine"], choices=list(FITS), help="recover's line fits"
    )
    ap.add_argument("--out", type=Path, default=None, help="folder for the recordings (kept; reused)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows as JSON")
    args = ap.parse_args(argv)

    from gridvision.rig import preset
    from gridvision.tools.limitbench import spin_trajectory

    fits = list(args.fits)
    if any("refine" in f for f in fits) and not _recover_has_refine():
        print("(gridvision recover has no --refine here: left out)", file=sys.stderr)
        fits = [f for f in fits if "refine" not in f]
    root = args.out or Path(tempfile.mkdtemp(prefix="independent-render-"))
    rig = preset("patent-dual")
    renders = [("raytrace", args.samples)] + [("exact", s) for s in args.exact_samples]
    rows = []
    print("| renderer | samples/pixel | inclination deg | line fit | ok/frames | RMS deg | max deg | mean error deg |")
    print("|---|---|---|---|---|---|---|---|")
    for inc in args.inclinations:
        traj = spin_trajectory(inc, args.frames)
        for kind, spp in renders:
            folder = root / f"{kind}{spp}-inc{inc:g}"
            render_s = _render(kind, spp, rig, traj, folder)
            per_pixel = spp * spp if kind == "raytrace" else spp
            for fit in fits:
                poses = folder / f"poses-{fit}.csv"
                cmd = [sys.executable, "-m", "gridvision", "recover", str(folder), "--rig", "patent-dual"]
                cmd += ["--init", "truth", "--out", str(poses), "--force", "--no-progress", *FITS[fit]]
                t0 = time.perf_counter()
                run = subprocess.run(cmd, capture_output=True, text=True)
                if run.returncode not in (0, 3):
                    print(run.stderr, file=sys.stderr)
                    return run.returncode
                e = _errors(poses, folder / "truth.csv")
                row = dict(
                    renderer=kind,
                    samples_per_pixel=per_pixel,
                    inclination_deg=inc,
                    line_fit=fit,
                    render_s=round(render_s, 1),
                    recover_s=round(time.perf_counter() - t0, 1),
                    **e,
                )
                rows.append(row)
                print(
                    f"| {kind} | {per_pixel} | {inc:g} | {fit} | {e['ok']}/{e['frames']} | {e['rms_deg']:.5f} | "
                    f"{e['max_deg']:.5f} | {e['mean_err_deg']:.5f} |",
                    flush=True,
                )
    print(f"(recordings in {root})", file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
