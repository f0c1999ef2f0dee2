"""Recovery accuracy and speed against issue 3's targets, on one core.

    python benchmarks/recover_bench.py [--random 1000] [--json out.json]

Frames are rendered in memory by the exact backend from the default ``patent-dual`` rig and
recovered from the images and the rig alone; errors are against the rendered truth
(gridvision.motion.evaluate: angle and |rotation| about stator X, Y, Z, in degrees).

Suites:
  table2-clean   the paper's six Table 2 motions at 30 fps, noise-free, tracked from the start
  table2-noisy   the same with 2 DN read noise (8 bit) and 0.7 px defocus
  random-noisy   N random orientations in a 45 deg shaft cone with full spin, each acquired
                 absolutely (no start): a plain grid gives ``ambiguous`` (spin modulo 5 deg), so
                 its error is taken modulo that symmetry; and the same with a grey-coded grid,
                 which is absolute
  rated-speed    constant-rate rotation at the rig's rated speed about random axes, at the
                 quarter window's readout frame rate, tracked (lock must never be lost)
  throughput     tracking frame pairs per second, quarter window vs full frame
"""

import argparse
import dataclasses
import json
import sys

import _onecore  # noqa: F401  (one thread, before numpy loads)
import numpy as np


def run_sequence(rig, traj, config, init=True, frames=None):
    """Render (once; pass ``frames`` back to reuse them) and track a trajectory; returns the
    estimates, the tracking seconds (rendering excluded) and the frames."""
    from gridvision.encoder.sequence import drive
    from gridvision.encoder.tracking import Tracker
    from gridvision.motion.trajectory import truth_velocity
    from gridvision.render.frames import rendered

    if frames is None:
        frames = list(rendered(rig, traj))
    trk = Tracker(
        rig,
        config,
        init_R=traj.R_stator_from_rotor[0] if init else None,
        init_w_rad_s=truth_velocity(traj.R_stator_from_rotor, traj.t_s) if init else None,
    )
    steps = list(drive(frames, {"run": trk}))
    return [s.estimates["run"] for s in steps], sum(s.seconds["run"] for s in steps), frames


def summarise(ests, R_true, modulo=0.0):
    from gridvision.motion.evaluate import error_stats, rotation_errors_deg

    R = np.array(
        [e.R_stator_from_rotor if e.R_stator_from_rotor is not None else np.full((3, 3), np.nan) for e in ests]
    )
    err = rotation_errors_deg(R, R_true, modulo)
    status = np.array([e.status for e in ests])
    ok = status == "ok"
    ok_err = err[ok, 0]
    prot = np.array([e.protection_deg for e in ests])[ok]
    ratio = ok_err / prot
    return {
        "frames": len(ests),
        **{s: int((status == s).sum()) for s in ("ok", "ambiguous", "lost")},
        **error_stats(err),
        "ok_above_0.5deg": int((ok_err > 0.5).sum()),
        "wrong_ok": int(np.sum(~(ok_err <= prot))),
        "max_err_over_protection": float(np.max(ratio)) if len(ratio) else float("nan"),
        "median_protection_deg": float(np.median(prot)) if len(prot) else float("nan"),
    }


def acquire_each(rig, traj, modulo):
    """Every frame acquired on its own (no start, no tracking)."""
    from gridvision.encoder.sequence import drive
    from gridvision.encoder.tracking import Tracker
    from gridvision.render.frames import rendered

    ests = [
        s.estimates["each"] for s in drive(rendered(rig, traj), {"each": Tracker(rig)}, fresh=lambda _: Tracker(rig))
    ]
    return summarise(ests, traj.R_stator_from_rotor, modulo)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random", type=int, default=1000, help="random orientations (default 1000)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--patent-only", action="store_true", help="only the patent-vs-lsq rows")
    args = ap.parse_args(argv)
    _onecore.pin_to_one_core()
    from gridvision.encoder.tracking import RecoverConfig
    from gridvision.motion.trajectory import random_cone, table2
    from gridvision.rig.spec import CodingSpec, preset, with_sensor_noise

    base = preset("patent-dual")
    noisy = with_sensor_noise(base)
    t2 = table2(frame_rate_hz=30.0)
    res = patent_rows(base, noisy, t2)
    if not args.patent_only:
        for name, rig in (("table2-clean", base), ("table2-noisy", noisy)):
            for window in ("quarter", "full"):
                ests, _, _ = run_sequence(rig, t2, RecoverConfig(window=window))
                res[f"{name}/{window}"] = summarise(ests, t2.R_stator_from_rotor)
        rc = random_cone(args.random, 45.0, seed=7)
        res["random-noisy/plain (modulo 5 deg spin)"] = acquire_each(noisy, rc, 5.0)
        grey = dataclasses.replace(noisy, grid=dataclasses.replace(noisy.grid, coding=CodingSpec(kind="grey")))
        res["random-noisy/grey-coded"] = acquire_each(grey, rc, 0.0)
        res.update(rated_and_throughput(base, noisy))
    report(res, args.json)
    return 0


def patent_rows(base, noisy, t2) -> dict:
    """The patent's closed forms (no least-squares step) and least squares on the same frames."""
    from gridvision.core.conventions import angle_between_rotations
    from gridvision.encoder.tracking import RecoverConfig

    res = {}
    for name, rig in (("table2-clean", base), ("table2-noisy", noisy)):
        lsq, _, frames = run_sequence(rig, t2, RecoverConfig(window="full"))
        pat, _, _ = run_sequence(rig, t2, RecoverConfig(solver="patent", window="full"), frames=frames)
        row = summarise(pat, t2.R_stator_from_rotor)
        both = [(a, b) for a, b in zip(lsq, pat) if a.status == b.status == "ok"]
        row["max_deg_from_lsq_same_frames"] = float(
            np.rad2deg(
                max(
                    (angle_between_rotations(a.R_stator_from_rotor, b.R_stator_from_rotor) for a, b in both),
                    default=np.nan,
                )
            )
        )
        res[f"{name}/full/patent"] = row
    return res


def rated_and_throughput(base, noisy) -> dict:
    from gridvision.encoder.tracking import RecoverConfig
    from gridvision.motion.trajectory import constant_rate, random_cone, table2
    from gridvision.rig.readout import frame_rate_hz, quarter_window
    from gridvision.rig.spec import Window

    res = {}
    q = quarter_window(base.sensors[0])
    fps = frame_rate_hz(base.sensors[0], q)
    rated = []
    # spun up from rest to the rated speed within the rated acceleration (cosine ramp, peak
    # pi/2 v / ramp), about the shaft of five tilted starts (the joint stays in its cone)
    ramp = np.pi / 2 * base.rated_speed_deg_s / base.rated_accel_deg_s2
    for k in range(5):
        R0 = random_cone(1, 30.0, seed=k).R_stator_from_rotor[0]
        traj = constant_rate(tuple(R0[:, 0]), base.rated_speed_deg_s, ramp + 0.25, fps, start=R0, ramp_s=ramp)
        ests, _, _ = run_sequence(noisy, traj, RecoverConfig())
        rated.append(summarise(ests, traj.R_stator_from_rotor))
    res[f"rated-speed {base.rated_speed_deg_s:g} deg/s at {fps:.0f} fps"] = {
        "frames": sum(r["frames"] for r in rated),
        **{s: sum(r[s] for r in rated) for s in ("ok", "ambiguous", "lost")},
        "max": [max(r["max"][i] for r in rated) for i in range(4)],
        "ok_above_0.5deg": sum(r["ok_above_0.5deg"] for r in rated),
        "wrong_ok": sum(r["wrong_ok"] for r in rated),
        "max_err_over_protection": max(r["max_err_over_protection"] for r in rated),
    }
    # throughput: tracking only (frames pre-rendered), best of 3
    traj = table2(("XYz",), frame_rate_hz=fps)
    thr = {}
    for window in ("quarter", "full"):
        _, _, frames = run_sequence(noisy, traj, RecoverConfig(window=window))
        best = min(run_sequence(noisy, traj, RecoverConfig(window=window), frames=frames)[1] for _ in range(3))
        thr[window] = len(frames) / best
    res["throughput frame pairs/s"] = {
        **thr,
        "quarter/full": thr["quarter"] / thr["full"],
        "readout_fps_quarter": fps,
        "readout_fps_full": frame_rate_hz(base.sensors[0], Window.full(192, 165)),
    }
    return res


def report(res: dict, json_path) -> None:
    print("gridvision recovery benchmark (patent-dual, one core); errors in deg: total / about X, Y, Z")
    for k, v in res.items():
        if "max" in v:
            stat = " ".join(f"{s}={v[s]}" for s in ("frames", "ok", "ambiguous", "lost") if s in v)
            print(f"{k:<48} {stat}")
            print(f"{'':<48} max  {' '.join(f'{x:.4f}' for x in v['max'])}")
            if "rms" in v:
                print(f"{'':<48} rms  {' '.join(f'{x:.4f}' for x in v['rms'])}")
            print(
                f"{'':<48} ok frames with error > 0.5 deg: {v['ok_above_0.5deg']}; wrong-ok (error > "
                f"protection_deg): {v['wrong_ok']}; max error / protection {v['max_err_over_protection']:.3f}"
                + (f"; median protection {v['median_protection_deg']:.4f} deg" if "median_protection_deg" in v else "")
                + (
                    f"; max angle from lsq on the same frames {v['max_deg_from_lsq_same_frames']:.4f} deg"
                    if "max_deg_from_lsq_same_frames" in v
                    else ""
                )
            )
        else:
            print(f"{k:<48} " + ", ".join(f"{a}={b:.1f}" for a, b in v.items()))
    if json_path:
        with open(json_path, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    sys.exit(main())
