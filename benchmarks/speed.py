"""One-core throughput of recovery and rendering, this implementation beside the previous one, in one run.

    python benchmarks/speed.py [--previous REV | --previous-src DIR] [--rounds 3] [--frames N]
                               [--first-command] [--rig-term] [--json out.json]

Everything runs pinned to one CPU with one BLAS/OpenMP thread (``_onecore``).  The previous
implementation is the package as it was at git revision ``REV`` (default: the last commit before
the issue-11 speed work), extracted with ``git archive`` into a temporary folder and imported in a
subprocess through ``PYTHONPATH``; the current one is this checkout's ``src``.  Both run the same
workloads in alternating subprocesses (``--rounds`` times each; the best round is reported, the
median beside it):

* **tracking**: the noisy Table 2 motion ``XYz`` (2 DN read noise at 8 bit, 0.7 px defocus) of the
  default ``patent-dual`` rig at the quarter window's readout frame rate (482 fps), rendered once
  here and recovered by both implementations from the same frames, tracked from the truth's start
  with every stage on -- the judge's residual, per-sensor and motion checks and the protection
  level ("integrity checks") included -- in the quarter window and the full frame; frame pairs per
  second over the tracker's own time (wall clock, and CPU time of the process);
* **rendering**: the ``patent-single`` rig's 192 x 165 sensor at 4 samples per pixel, random poses,
  reflectance and image formation to 8-bit DN, full frame and quarter window;

each also as a multiple of the sensor's 482 fps quarter-window frame rate; and the poses of the two
implementations are compared frame by frame (largest quaternion difference, statuses).

``--first-command``: the wall time of ``gridvision demo`` (render, recover, report) from an empty
numba cache (``NUMBA_CACHE_DIR`` pointed at a new folder): the previous implementation, the
current one without a warm-up, ``gridvision warmup`` itself, and the current one after it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _onecore  # noqa: F401  (one thread, before numpy loads)
import numpy as np

REPO = Path(__file__).resolve().parents[1]
#: the last commit before the speed work of issue 11 (the "previous implementation")
PREVIOUS = "f3400f1"
SENSOR_FPS_TEXT = "482 fps"


# --------------------------------------------------------------------------- workers (subprocesses)


def _worker_track(data: str, out: str, repeats: int) -> dict:
    from gridvision.encoder.tracking import RecoverConfig, Tracker
    from gridvision.rig.spec import Window, preset, with_sensor_noise

    z = dict(np.load(data))
    rig = with_sensor_noise(preset("patent-dual"))
    if os.environ.get("GV_SPEED_RIG_TERM"):
        # --rig-term: a rig that states tight tolerances, so that every frame pays the rig term
        # of its protection level (docs/protection.md) and the frames stay ok
        import dataclasses

        from gridvision.rig.uncertainty import UncertaintySpec

        rig = dataclasses.replace(
            rig,
            uncertainty=UncertaintySpec(
                principal_point_px=0.1,
                focal_length_rel=1e-4,
                mount_rotation_deg=0.01,
                mount_offset_mm=0.01,
                radius_mm=0.005,
                grid_line_mm=0.002,
            ),
        )
    names = [c.name for c in rig.cameras]
    full = {c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}
    frames = [({n: (np.ascontiguousarray(z[n][i]), full[n]) for n in names}, float(t)) for i, t in enumerate(z["t_s"])]
    res, poses = {}, {}
    for window in ("quarter", "full"):
        cfg = RecoverConfig(window=window)
        warm = Tracker(rig, cfg, init_R=z["R0"], init_w_rad_s=z["w0"])
        for im, t in frames[:50]:  # compile / load the kernels outside the timing
            warm.step(im, t)
        best_wall = best_cpu = np.inf
        for _ in range(repeats):
            trk = Tracker(rig, cfg, init_R=z["R0"], init_w_rad_s=z["w0"])
            wall = 0.0
            c0 = time.process_time()
            ests = []
            for im, t in frames:
                w0 = time.perf_counter()
                ests.append(trk.step(im, t))
                wall += time.perf_counter() - w0
            best_cpu = min(best_cpu, time.process_time() - c0)
            best_wall = min(best_wall, wall)
        res[window] = {"frames": len(frames), "wall_fps": len(frames) / best_wall, "cpu_fps": len(frames) / best_cpu}
        poses[window] = np.array(
            [e.R_stator_from_rotor if e.R_stator_from_rotor is not None else np.full((3, 3), np.nan) for e in ests]
        )
        poses[window + "_status"] = np.array([e.status for e in ests])
    np.savez(out, **poses)
    return res


def _worker_render(n_poses: int, repeats: int) -> dict:
    import dataclasses

    from gridvision.motion.trajectory import random_cone
    from gridvision.render import RigRenderer
    from gridvision.rig.readout import quarter_window
    from gridvision.rig.spec import preset

    base = preset("patent-single")
    rig = dataclasses.replace(base, render=dataclasses.replace(base.render, samples_per_pixel=4))
    poses = random_cone(n_poses, 45.0, seed=0).R_stator_from_rotor
    res = {}
    for name, windows in (("full", None), ("quarter", {"Q1": quarter_window(base.sensors[0])})):
        r = RigRenderer(rig, windows=windows)
        r.render(poses[0])  # compile / load outside the timing
        best_wall = best_cpu = np.inf
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            for i, R in enumerate(poses):
                r.render(R, frame_index=i)
            best_wall = min(best_wall, time.perf_counter() - w0)
            best_cpu = min(best_cpu, time.process_time() - c0)
        res[name] = {"frames": n_poses, "wall_fps": n_poses / best_wall, "cpu_fps": n_poses / best_cpu}
    return res


# --------------------------------------------------------------------------- the driver


def _previous_src(rev: str, tmp: Path) -> Path:
    dest = tmp / "previous"
    dest.mkdir()
    arch = subprocess.run(
        ["git", "-C", str(REPO), "archive", rev, "src/gridvision"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=arch, check=True)
    return dest / "src"


def _run_worker(src: Path, args: list[str], env_extra: dict | None = None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), **(env_extra or {}))
    out = subprocess.run(
        [sys.executable, __file__, "--worker", *args], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _render_dataset(path: Path, n_frames: int | None) -> int:
    from gridvision.motion.trajectory import table2, truth_velocity
    from gridvision.render.frames import rendered
    from gridvision.rig.readout import frame_rate_hz, quarter_window
    from gridvision.rig.spec import preset, with_sensor_noise

    base = preset("patent-dual")
    rig = with_sensor_noise(base)
    fps = frame_rate_hz(base.sensors[0], quarter_window(base.sensors[0]))
    traj = table2(("XYz",), frame_rate_hz=fps)
    idx = range(len(traj) if n_frames is None else min(n_frames, len(traj)))
    imgs = {c.name: [] for c in rig.cameras}
    for fr in rendered(rig, traj, frames=idx):
        for n, (img, _) in fr.images.items():
            imgs[n].append(img)
    np.savez(
        path,
        t_s=traj.t_s[: len(idx)],
        R0=traj.R_stator_from_rotor[0],
        w0=truth_velocity(traj.R_stator_from_rotor, traj.t_s),
        **{n: np.stack(v) for n, v in imgs.items()},
    )
    return len(idx)


def _quat_diff(Ra: np.ndarray, Rb: np.ndarray) -> float:
    from scipy.spatial.transform import Rotation

    ok = np.isfinite(Ra).all((1, 2)) & np.isfinite(Rb).all((1, 2))
    if not ok.any():
        return float("nan")
    qa = Rotation.from_matrix(Ra[ok]).as_quat()
    qb = Rotation.from_matrix(Rb[ok]).as_quat()
    qb *= np.sign(np.sum(qa * qb, 1))[:, None]
    return float(np.abs(qa - qb).max())


def _first_command(prev: Path, cur: Path, tmp: Path) -> dict:
    """Wall seconds of ``gridvision demo`` from an empty numba cache."""

    def demo(src: Path, cache: Path, tag: str) -> float:
        out = tmp / f"demo-{tag}"
        code = "import sys; from gridvision.cli import main; sys.exit(main(sys.argv[1:]))"
        env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(cache))
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-c", code, "demo", "--out", str(out)], env=env, check=True, capture_output=True
        )
        return time.perf_counter() - t0

    def warmup(src: Path, cache: Path) -> float:
        code = "import sys; from gridvision.cli import main; sys.exit(main(['warmup']))"
        env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(cache))
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True)
        return time.perf_counter() - t0

    res = {
        "previous, empty cache": demo(prev, tmp / "nc-prev", "prev"),
        "previous, warm cache (second run)": demo(prev, tmp / "nc-prev", "prev2"),
        "current, empty cache, no warm-up": demo(cur, tmp / "nc-cur", "cur"),
    }
    res["gridvision warmup (once, at install)"] = warmup(cur, tmp / "nc-warm")
    res["current, after the warm-up"] = demo(cur, tmp / "nc-warm", "warm")
    res["current, warm cache (second run)"] = demo(cur, tmp / "nc-warm", "warm2")
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--previous", default=PREVIOUS, help=f"git revision of the previous implementation ({PREVIOUS})")
    ap.add_argument("--previous-src", default=None, help="or its src folder (instead of --previous)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating runs of each implementation (default 3)")
    ap.add_argument("--repeats", type=int, default=2, help="timed passes per run, best kept (default 2)")
    ap.add_argument("--frames", type=int, default=None, help="tracking frames (default all 2411 of XYz)")
    ap.add_argument("--render-poses", type=int, default=400)
    ap.add_argument("--first-command", action="store_true", help="also time `gridvision demo` from an empty cache")
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--rig-term",
        action="store_true",
        help="the current implementation tracks with a rig that states tolerances (the rig term's cost)",
    )
    ap.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    _onecore.pin_to_one_core()
    if args.worker:
        kind, *rest = args.worker
        res = (
            _worker_track(rest[0], rest[1], int(rest[2]))
            if kind == "track"
            else _worker_render(int(rest[0]), int(rest[1]))
        )
        print(json.dumps(res))
        return 0
    cur = REPO / "src"
    with tempfile.TemporaryDirectory(prefix="gv-speed-") as td:
        tmp = Path(td)
        prev = Path(args.previous_src) if args.previous_src else _previous_src(args.previous, tmp)
        data = tmp / "xyz.npz"
        n = _render_dataset(data, args.frames)
        impls = {"previous": prev, "current": cur}
        runs = {k: {"track": [], "render": []} for k in impls}
        for _ in range(args.rounds):
            for name, src in impls.items():
                env = {"GV_SPEED_RIG_TERM": "1"} if args.rig_term and name == "current" else None
                runs[name]["track"].append(
                    _run_worker(src, ["track", str(data), str(tmp / f"poses-{name}.npz"), str(args.repeats)], env)
                )
                runs[name]["render"].append(_run_worker(src, ["render", str(args.render_poses), str(args.repeats)]))
        pa, pc = np.load(tmp / "poses-previous.npz"), np.load(tmp / "poses-current.npz")
        agree = {
            w: {
                "max_quaternion_difference": _quat_diff(pa[w], pc[w]),
                "same_status": int((pa[w + "_status"] == pc[w + "_status"]).sum()),
                "frames": len(pa[w + "_status"]),
                "ok_current": int((pc[w + "_status"] == "ok").sum()),
            }
            for w in ("quarter", "full")
        }
        first = _first_command(prev, cur, tmp) if args.first_command else None
    report(runs, agree, first, n, args)
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "agreement": agree, "first_command_s": first}, indent=2))
    return 0


def _stat(rows: list, key: str, mode: str, field: str) -> tuple[float, float]:
    v = [r[mode][field] for r in rows]
    return max(v), float(np.median(v))


def report(runs: dict, agree: dict, first: dict | None, n: int, args) -> None:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cpu = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
    print(f"gridvision speed, one core (CPU {cpu}, 1 BLAS thread; load average {load:.2f} at the end)")
    print(
        f"best of {args.rounds} alternating runs x {args.repeats} passes [median of the runs] "
        f"(CPU time of the process); x {SENSOR_FPS_TEXT}: the current implementation's rate over the sensor's "
        f"quarter-window frame rate"
    )
    print(f"previous implementation: {args.previous_src or 'git ' + args.previous}; current: this checkout")
    rows = [
        ("tracking, quarter window", "track", "quarter", "frame pairs/s"),
        ("tracking, full frame", "track", "full", "frame pairs/s"),
        ("rendering 4 spp, full frame", "render", "full", "frames/s"),
        ("rendering 4 spp, quarter window", "render", "quarter", "frames/s"),
    ]
    print(f"{'':<44}{'previous':>22}{'current':>22}{'speed-up':>10}{'x ' + SENSOR_FPS_TEXT:>12}")
    for label, key, mode, unit in rows:
        cells, best = [], {}
        for impl in ("previous", "current"):
            bw, mw = _stat(runs[impl][key], key, mode, "wall_fps")
            bc, _ = _stat(runs[impl][key], key, mode, "cpu_fps")
            best[impl] = bw
            cells.append(f"{bw:7.0f} [{mw:5.0f}] ({bc:5.0f})")
        print(
            f"{label + ' (' + unit + ')':<44}{cells[0]:>22}{cells[1]:>22}{best['current'] / best['previous']:9.2f}x"
            f"{best['current'] / 482.0:11.2f}x"
        )
    print(f"tracking frames: noisy Table 2 XYz at 482 fps, {n} frame pairs, every frame judged")
    for w, a in agree.items():
        print(
            f"poses, {w}: {a['same_status']} of {a['frames']} frames with the same status ({a['ok_current']} ok), "
            f"largest quaternion difference current vs previous {a['max_quaternion_difference']:.2g}"
        )
    if first:
        print("first command, `gridvision demo` from an empty numba cache (wall s):")
        for k, v in first.items():
            print(f"  {k:<40} {v:6.1f}")


if __name__ == "__main__":
    sys.exit(main())
