"""Calibration end to end, through the command line, as a workshop would run it.

1. Render a calibration recording of the deliberately mis-built rig ``patent-dual-misbuilt``
   (each CCD tilted 1 deg and shifted 0.3 mm, focal lengths 2 % off, principal points 3 px off,
   k1 = -0.15; 2 DN noise, 0.7 px blur): the built-in ``hand`` motion, 300 frames at 50 fps.
2. ``gridvision calibrate`` it, starting from the nominal ``patent-dual``.
3. Render a second recording (another hand motion at 250 fps, fast enough for the rated
   360 deg/s to settle the plain grid's identity by continuity) and ``gridvision recover`` it
   with the true rig, the nominal rig and the calibrated rig (``--init truth``; ``--line-fit
   profile``: with the profile line-centre estimator instead of the centroid).
4. Print, per rig: frames ok / ambiguous / lost, RMS and largest error of the ok frames
   against the rendered truth (scipy rotations), wrong-ok (error > protection level), and the
   ratio calibrated / true.

Run: ``.venv/bin/python benchmarks/calibration.py [--out DIR] [--no-home] [--line-fit profile] [--refine photometric]``
(about a minute here, 4 with ``--line-fit profile``; ``--no-home`` calibrates without the known
first pose; the last column is the error after removing one constant rotation, the one the
images cannot show without ``--home``).
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

GV = [sys.executable, "-m", "gridvision.cli"]


def run(args: list[str]) -> None:
    print("$ gridvision " + " ".join(args), flush=True)
    subprocess.run([*GV, *args], check=False)


def read(path: Path, cols: tuple[str, ...]) -> dict:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {c: np.array([r[c] for r in rows]) for c in cols}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="work folder (default a temporary one)")
    ap.add_argument("--no-home", action="store_true", help="calibrate without --home")
    ap.add_argument(
        "--line-fit",
        choices=("centroid", "profile"),
        default="centroid",
        help="the line-centre estimator of the recovery step (recover --line-fit; default centroid)",
    )
    ap.add_argument(
        "--refine",
        choices=("none", "photometric"),
        default="none",
        help="the recovery step's last step (recover --refine; default none)",
    )
    a = ap.parse_args()
    work = Path(a.out or tempfile.mkdtemp(prefix="gv-calibration-"))
    work.mkdir(parents=True, exist_ok=True)
    check = work / "check.toml"
    check.write_text('[trajectory]\nkind = "hand"\nframe_rate_hz = 250.0\nduration_s = 2.0\nseed = 11\n')
    run(
        [
            "render",
            "--rig",
            "patent-dual-misbuilt",
            "--trajectory",
            "hand",
            "--out",
            str(work / "calrec"),
            "--workers",
            "2",
            "--force",
            "--no-progress",
        ]
    )
    run(
        [
            "render",
            "--rig",
            "patent-dual-misbuilt",
            "--trajectory",
            str(check),
            "--out",
            str(work / "checkrec"),
            "--workers",
            "2",
            "--force",
            "--no-progress",
        ]
    )
    home = [] if a.no_home else ["--home", "1,0,0,0"]
    run(
        [
            "calibrate",
            str(work / "calrec"),
            "--rig",
            "patent-dual",
            "--out",
            str(work / "calibrated.toml"),
            "--report",
            str(work / "report"),
            *home,
            "--force",
            "--no-progress",
        ]
    )
    truth = read(work / "checkrec" / "truth.csv", ("qw", "qx", "qy", "qz"))
    R_true = Rotation.from_quat(np.stack([truth[k].astype(float) for k in ("qx", "qy", "qz", "qw")], 1))
    results = {}
    for name, rig in (
        ("true", "patent-dual-misbuilt"),
        ("nominal", "patent-dual"),
        ("calibrated", str(work / "calibrated.toml")),
    ):
        out = work / f"poses-{name}.csv"
        run(
            [
                "recover",
                str(work / "checkrec"),
                "--rig",
                rig,
                "--out",
                str(out),
                "--init",
                "truth",
                "--line-fit",
                a.line_fit,
                "--refine",
                a.refine,
                "--force",
                "--no-progress",
            ]
        )
        p = read(out, ("status", "qw", "qx", "qy", "qz", "protection_deg"))
        st = p["status"]
        ok = st == "ok"
        err = np.full(len(st), np.nan)
        have = np.array([v != "" for v in p["qw"]])
        if have.any():
            q = np.stack([p[k][have].astype(float) for k in ("qx", "qy", "qz", "qw")], 1)
            err[have] = np.rad2deg((Rotation.from_quat(q) * R_true[np.flatnonzero(have)].inv()).magnitude())
        # the one constant stator-frame rotation the images cannot show (no --home): fitted over ok frames
        aligned = np.nan
        if ok.any():
            q = np.stack([p[k][ok].astype(float) for k in ("qx", "qy", "qz", "qw")], 1)
            D = Rotation.from_quat(q) * R_true[np.flatnonzero(ok)].inv()
            G = D.mean()
            aligned = float(np.sqrt(np.mean(np.rad2deg((G.inv() * D).magnitude()) ** 2)))
        prot = np.array([float(v) if v not in ("", "nan") else np.nan for v in p["protection_deg"]])
        results[name] = dict(
            n=len(st),
            ok=int(ok.sum()),
            amb=int((st == "ambiguous").sum()),
            lost=int((~ok & (st != "ambiguous")).sum()),
            rms=float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else np.nan,
            max=float(np.max(err[ok])) if ok.any() else np.nan,
            wrong_ok=int(np.sum(err[ok] > prot[ok])),
            aligned=aligned,
        )
    print()
    print(
        f"check recording: {results['true']['n']} frames, hand motion at 250 fps, patent-dual-misbuilt "
        f"(2 DN, 0.7 px), --init truth, least squares, quarter window, --line-fit {a.line_fit}, "
        f"--refine {a.refine}; calibration "
        f"{'without' if a.no_home else 'with'} --home"
    )
    print(
        "| rig | ok | ambiguous | lost | RMS error of ok (deg) | largest (deg) | wrong-ok | RMS after removing "
        "one constant rotation (deg) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, r in results.items():
        print(
            f"| {name} | {r['ok']} | {r['amb']} | {r['lost']} | {r['rms']:.5f} | {r['max']:.5f} | "
            f"{r['wrong_ok']} | {r['aligned']:.5f} |"
        )
    ratio = results["calibrated"]["rms"] / results["true"]["rms"]
    print(f"\ncalibrated / true RMS: {ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
