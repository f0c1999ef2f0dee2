"""The live encoder's latency, drops and CPU share at the patent's frame rates (issue 18).

    python benchmarks/live.py [--rates 480,893] [--seconds 2] [--source replay|sim] [--all-cores]
                              [--json out.json]

The dual rig (preset ``patent-dual``) through its quarter window: a constant-rate rotation
(the shaft tilted 20 deg, turned at 90 deg/s about the stator's X axis, so that it sweeps a cone
inside the workspace; within the rated motion) at each frame rate, delivered in
real time by a ``replay:`` source (a recording rendered beforehand at that rate, quarter
windows, PNG) or a ``sim:`` source (the renderer in the capture threads, so rendering competes
with tracking), tracked from the first frame's pose by ``gridvision.live.track``: capture
threads, pairing, the drop-oldest queue (2 frame sets), the tracker.  Latency is
``t_sent_s - t_capture_s`` (time.monotonic) of every frame set that reached the tracker; CPU
share is the process's CPU time over the wall time of the run (1.0 = one core busy).  The
latency is split into the wait (delivery and queue, ``t_taken_s - t_capture_s``) and the
computation (``t_sent_s - t_taken_s``: tracking the frame set and handing it on).  Every frame
set of the motion is tracked, dropped by the queue, or skipped by the sources (both sensors
skip the same frames; the figure is per sensor).

The rig is declared progressive (``interlaced = "progressive"``: the frames are gridvision's
renders, one exposure each), so the judge's combing test (about 0.9 ms a frame pair) is not run;
``--combing-test`` keeps it, as for a camera whose rig file does not say.

By default the process is pinned to one CPU (the issue's budget is "on one core", so capture,
pairing and tracking share it); ``--all-cores`` leaves it free.  The issue's budget: p99 <= 2 ms
at 480 fps, no drops at 893 fps.  Report the machine (nproc, load) with the figures: on a
shared machine other processes take the core too.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import _onecore
import numpy as np


def recording(rig, rate_hz: float, seconds: float, out):
    """A recording of the benchmark's motion at ``rate_hz`` through the quarter windows."""
    from gridvision.core.conventions import exp_so3
    from gridvision.motion.trajectory import constant_rate
    from gridvision.render.dataset import render_dataset
    from gridvision.rig.readout import quarter_window

    # the shaft tilted 20 deg, then turned at 90 deg/s about the stator's X axis (the rest shaft):
    # the shaft sweeps a cone of 20 deg inclination, inside the workspace however long the run
    # (a turn about Z, as before, tilted the shaft past the rig's cone within a second)
    start = exp_so3(np.deg2rad(20.0) * np.array([0.0, 0.0, 1.0]))
    traj = constant_rate((1.0, 0.0, 0.0), 90.0, seconds, rate_hz, start=start)
    render_dataset(rig, traj, out, windows={c.name: quarter_window(c.spec) for c in rig.cameras})
    return traj


def measure(rig, sources: dict, init_R) -> dict:
    from gridvision import live

    live.engine.warmup(rig)
    stats = live.LiveStats()
    out = [
        (le.t_sent_s - le.t_capture_s, le.t_sent_s - le.t_taken_s)
        for le in live.track(rig, sources, init_R, stats=stats)
    ]
    wall = stats.t_end_s - stats.t_start_s
    lat_ms = np.array([a for a, _ in out]) * 1e3
    comp_ms = np.array([b for _, b in out]) * 1e3
    return {
        "frame_sets": stats.frames,
        "captured": dict(stats.captured),
        "dropped": stats.dropped,
        "unpaired": stats.unpaired,
        "clock_faults": stats.clock_faults,
        "skipped": dict(stats.skipped),
        "ok_share": stats.counts.get("ok", 0) / max(stats.frames, 1),
        "p50_ms": float(np.percentile(lat_ms, 50)),
        "p99_ms": float(np.percentile(lat_ms, 99)),
        "max_ms": float(lat_ms.max()),
        "cpu_share": stats.cpu_s / wall,
        "wall_s": wall,
        "compute_p50_ms": float(np.percentile(comp_ms, 50)),
        "compute_p99_ms": float(np.percentile(comp_ms, 99)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", default="480,893", help="frame rates (Hz), comma separated (default 480,893)")
    ap.add_argument("--seconds", type=float, default=2.0, help="seconds of motion per rate (default 2)")
    ap.add_argument("--source", choices=("replay", "sim"), default="replay", help="replay (default) or sim")
    ap.add_argument("--all-cores", action="store_true", help="do not pin the process to one CPU")
    ap.add_argument(
        "--combing-test",
        action="store_true",
        help="keep the rig's interlaced = none (every frame tested for combing, as for a camera not "
        "declared); default: the rig declared progressive (the frames are gridvision's renders)",
    )
    ap.add_argument("--json", default=None, help="write the figures here")
    args = ap.parse_args()
    if not args.all_cores:
        _onecore.pin_to_one_core()
    from gridvision.rig import load_rig

    rig = load_rig("patent-dual")
    if not args.combing_test:
        from gridvision.io.fields import with_interlaced

        rig = with_interlaced(rig, "progressive")
    load = os.getloadavg()
    print(
        f"machine: {os.cpu_count()} CPUs, {len(os.sched_getaffinity(0))} usable by this process, "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; source {args.source}; combing test "
        f"{'on' if args.combing_test else 'off (the rig declared progressive)'}"
    )
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rate in [float(r) for r in args.rates.split(",")]:
            if args.source == "replay":
                d = os.path.join(tmp, f"r{rate:g}")
                traj = recording(rig, rate, args.seconds, d)
                sources = {c.name: f"replay:{d}" for c in rig.cameras}
            else:
                from gridvision.motion.trajectory import constant_rate

                traj = constant_rate((0.0, 0.0, 1.0), 90.0, args.seconds, rate)
                path = os.path.join(tmp, f"t{rate:g}.csv")
                from gridvision import io as gio

                rows_t = gio.truth_rows(traj.t_s, traj.R_stator_from_rotor)
                with open(path, "w") as fh:
                    fh.write("t_s,qw,qx,qy,qz\n")
                    for r in rows_t:
                        fh.write(f"{r['t_s']},{r['qw']},{r['qx']},{r['qy']},{r['qz']}\n")
                sources = {c.name: f"sim:{path}@{rate:g}" for c in rig.cameras}
            r = measure(rig, sources, traj.R_stator_from_rotor[0])
            rows[rate] = r
            print(
                f"{rate:6.0f} fps: {r['frame_sets']} frame sets of {len(traj)}, latency p50 {r['p50_ms']:.3f} ms "
                f"p99 {r['p99_ms']:.3f} ms max {r['max_ms']:.3f} ms, dropped {r['dropped']}, unpaired "
                f"{r['unpaired']}, skipped by the sources {max(r['skipped'].values(), default=0)}, "
                f"ok {r['ok_share']:.1%}, CPU {r['cpu_share']:.0%} of one core; of the latency, "
                f"computing (t_sent - t_taken) p50 {r['compute_p50_ms']:.3f} ms p99 {r['compute_p99_ms']:.3f} ms",
                flush=True,
            )
    load = os.getloadavg()
    print(f"load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"argv": sys.argv, "cpus": os.cpu_count(), "rates": rows, "time": time.ctime()}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
