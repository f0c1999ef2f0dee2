"""One recording of a mis-built rig recovered with a nominal, a calibrated and the exact rig file:
protection level, share ok, error (docs/protection.md).

    python benchmarks/protection_table.py [--out DIR] [--frames-s 2.0]

Renders (``gridvision render``) a hand-turned calibration recording and a tracked test recording
of ``patent-dual-misbuilt`` (the truth, exact), calibrates the nominal ``patent-dual`` from the
first with and without ``--home`` (``gridvision calibrate``), and recovers the test recording
(``gridvision recover --init truth``) with: the nominal rig as a hand-written file (no
``[uncertainty]``: workshop tolerances), the same file declared exact (what every rig was before
issue 19), both calibrated rigs, and the exact truth.  Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def _gv(*args, made=None):
    """Run a gridvision command (skipped when its output ``made`` exists; a recover whose frames
    are all rejected exits 2 but writes its CSV)."""
    if made is not None and Path(made).exists():
        return None
    r = subprocess.run(
        [sys.executable, "-m", "gridvision", *map(str, args), "--no-progress"], capture_output=True, text=True
    )
    if r.returncode != 0 and not (made is not None and Path(made).exists()):
        raise SystemExit(f"gridvision {' '.join(map(str, args))} failed:\n{r.stderr}")
    return r


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _quat(r):
    return np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")])


def _angle_deg(qa, qb):
    return float(np.degrees(2 * np.arccos(min(1.0, abs(float(qa @ qb))))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="keep the files here (default: a temporary folder)")
    ap.add_argument("--frames-s", type=float, default=2.0, help="duration of the test recording (s, 30 fps)")
    ap.add_argument(
        "--truth",
        default="patent-dual-misbuilt",
        help="the rig that renders both recordings: a preset, or 'pp-2-1' (patent-dual with 2 DN, 0.7 px "
        "and both principal points (2, 1) px off centre: issue 19's first case)",
    )
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="gv-prot-") as td:
        d = Path(args.out or td)
        d.mkdir(parents=True, exist_ok=True)
        (d / "hand.toml").write_text('[trajectory]\nkind = "hand"\nframe_rate_hz = 40.0\nduration_s = 4.0\nseed = 3\n')
        (d / "test.toml").write_text(
            f'[trajectory]\nkind = "hand"\nframe_rate_hz = 30.0\nduration_s = {args.frames_s}\nseed = 11\n'
        )
        from gridvision.rig import preset, rig_to_toml

        truth_rig = args.truth
        if args.truth == "pp-2-1":
            import dataclasses

            from gridvision.rig import with_sensor_noise

            base = with_sensor_noise(preset("patent-dual"))
            ss = tuple(
                dataclasses.replace(s, principal_point_px=((s.width_px - 1) / 2 + 2.0, (s.height_px - 1) / 2 + 1.0))
                for s in base.sensors
            )
            truth_rig = d / "truth-pp.toml"
            truth_rig.write_text(rig_to_toml(dataclasses.replace(base, name="pp-2-1", sensors=ss)))
        _gv("render", "--rig", truth_rig, "--trajectory", d / "hand.toml", "--out", d / "calrec", made=d / "calrec")
        _gv("render", "--rig", truth_rig, "--trajectory", d / "test.toml", "--out", d / "test", made=d / "test")

        text = rig_to_toml(preset("patent-dual"))
        nominal = text.split("[uncertainty]")[0] + "\n[[sensor]]" + text.split("[[sensor]]", 1)[1]
        (d / "nominal.toml").write_text(nominal)  # hand-written: workshop tolerances
        (d / "nominal-exact.toml").write_text(nominal + "\n[uncertainty]\nexact = true\n")
        _gv(
            "calibrate",
            d / "calrec",
            "--rig",
            d / "nominal.toml",
            "--out",
            d / "cal-home.toml",
            "--home",
            "1,0,0,0",
            made=d / "cal-home.toml",
        )
        _gv(
            "calibrate",
            d / "calrec",
            "--rig",
            d / "nominal.toml",
            "--out",
            d / "cal-nohome.toml",
            made=d / "cal-nohome.toml",
        )
        truth = {int(r["frame"]): _quat(r) for r in _rows(d / "test" / "truth.csv")}
        rigs = [
            ("nominal, hand-written (workshop tolerances)", d / "nominal.toml"),
            ("nominal declared exact (before issue 19)", d / "nominal-exact.toml"),
            ("calibrated with --home", d / "cal-home.toml"),
            ("calibrated without --home", d / "cal-nohome.toml"),
            ("exact (the truth's rig file)", d / "test" / "rig.toml"),
        ]
        print(
            f"test recording: {len(truth)} frames of {args.truth} (hand motion, 30 fps, 2 DN, 0.7 px), "
            f"recover --init truth\n"
        )
        print(
            "| rig file | ok | protection_deg of ok frames (median / max) | error of ok frames (median / max) deg "
            "| ok beyond protection | first reason not ok |"
        )
        print("|---|---|---|---|---|---|")
        for label, rig in rigs:
            out = d / f"poses-{Path(str(rig)).stem}.csv"
            out.unlink(missing_ok=True)
            _gv("recover", d / "test", "--rig", rig, "--out", out, "--init", "truth", made=out)
            rows = _rows(out)
            ok = [r for r in rows if r["status"] == "ok"]
            pl = np.array([float(r["protection_deg"]) for r in ok])
            err = np.array([_angle_deg(_quat(r), truth[int(r["frame"])]) for r in ok])
            why = next((r["reason"] for r in rows if r["status"] != "ok"), "")

            def f(a):
                return f"{np.median(a):.3f} / {a.max():.3f}" if len(a) else "-"

            print(f"| {label} | {len(ok)} / {len(rows)} | {f(pl)} | {f(err)} | {int((err > pl).sum())} | {why[:110]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
