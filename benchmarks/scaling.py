"""Scaling out on Dask: render and recover throughput with 1 and 2 workers, the serial parts
(the driver's stitch and CSV, the scheduler's per-task cost), and the memory peak of a
100,000-frame recover and of a 1,000-point sweep.

    python benchmarks/scaling.py [--frames 3000] [--memory-frames 100000] [--sweep-points 1000]
                                 [--skip-memory] [--json out.json]
    python benchmarks/scaling.py memory-recover N      # one memory run (a fresh process)
    python benchmarks/scaling.py memory-sweep N
    python benchmarks/scaling.py memory-folder N [N ...]   # `gridvision recover` on a real folder

Throughput: a wandering hand motion (gridvision.motion.trajectory.wander) of ``--frames`` frames at
200 fps on the patent-dual rig (2 DN read noise), rendered into a temporary folder and
recovered from the truth's start: in this process (--scheduler none, one process), by the
``multiprocessing`` pool of ``--workers 2``, and on a LocalCluster of 1 and of 2 single-threaded
workers, each cluster warmed up first (its workers import gridvision and load the compiled
kernels) so that the figures are the steady state; the cluster's start is timed on its own.

Memory: each size runs in a fresh process, so ``ru_maxrss`` is that run's peak (driver
process: imports and all; the workers' peaks from ``client.run``); ``tracemalloc`` gives the
driver's Python allocations during the run alone.  The 100,000-frame recording is one rendered
frame pair repeated (a FrameSet whose file map returns the same PNG for every frame number),
so nothing but two PNGs is written; it is recovered at rest from the rendered pose, chunks of
2,000 frames, the poses CSV streamed to a temporary file.  The sweep's points are tiny (one
sensor, the lock case alone: 2 frames at 360 deg/s), so the figure is the driver's bookkeeping.
The temporary folders are removed at the end.
"""

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

import _onecore  # noqa: F401  (one BLAS thread in this process, before numpy loads)
import numpy as np


class RepeatedFiles(Mapping):
    """frame number -> the same Path for 0 <= k < n: a recording of one frame repeated, without
    a dict of n entries (picklable by value: the workers get this class from cloudpickle)."""

    def __init__(self, path, n):
        self.path, self.n = Path(path), int(n)

    def __getitem__(self, k):
        if 0 <= k < self.n:
            return self.path
        raise KeyError(k)

    def __contains__(self, k):
        return isinstance(k, (int, np.integer)) and 0 <= k < self.n

    def __iter__(self):
        return iter(range(self.n))

    def __len__(self):
        return self.n


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _worker_peaks_mb(engine) -> list:
    def peak():
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    return sorted(engine.client.run(peak).values())


# --------------------------------------------------------------------------- throughput


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def throughput(frames: int, tmp: Path, repeat: int = 1) -> dict:
    from gridvision.encoder.batch import recover_folder
    from gridvision.motion.trajectory import wander
    from gridvision.render.dataset import render_dataset
    from gridvision.rig.spec import preset, with_sensor_noise
    from gridvision.tools.cluster import Engine

    rig = with_sensor_noise(preset("patent-dual"))
    traj = wander(duration_s=(frames - 1) / 200.0, frame_rate_hz=200.0, seed=3)
    warm = wander(duration_s=63 / 200.0, frame_rate_hz=200.0, seed=4)
    out = {"frames": len(traj), "sensors": len(rig.sensors)}

    def timed(fn):
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0

    def measure(key, fn, cpu, workers):
        """Best of ``repeat`` runs: frames/s, the CPU seconds the workers got per wall second
        and worker (1.0: each had its core all the time; less: the machine was shared), frames
        per CPU second, and the load average."""
        best = None
        for _ in range(repeat):
            c0 = cpu()
            t = timed(fn)
            got = (len(traj) / t, (cpu() - c0) / (t * workers), os.getloadavg()[0], cpu() - c0)
            best = got if best is None or got[0] > best[0] else best
        out[f"{key}_fps"], out[f"{key}_cpu_share"], out[f"{key}_load"], cpu_s = best
        out[f"{key}_fps_per_cpu_s"] = len(traj) / cpu_s if cpu_s > 0 else float("nan")

    def here_cpu():
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    # in this process, and the multiprocessing pool (its start included: spawn + import)
    render_dataset(rig, warm, tmp / "warm")  # this process's kernels loaded
    k = iter(range(10**6))
    measure("render_one_process", lambda: render_dataset(rig, traj, tmp / f"r0-{next(k)}"), here_cpu, 1)
    measure("render_pool2", lambda: render_dataset(rig, traj, tmp / f"rp-{next(k)}", workers=2), here_cpu, 2)
    ds = tmp / "r0-0"
    recover_folder(tmp / "warm", rig, tmp / "warm.csv", init="truth")
    measure(
        "recover_one_process", lambda: recover_folder(ds, rig, tmp / "p0.csv", init="truth", keep=False), here_cpu, 1
    )
    measure(
        "recover_pool2",
        lambda: recover_folder(ds, rig, tmp / "pp.csv", init="truth", workers=2, keep=False),
        here_cpu,
        2,
    )
    for w in (1, 2):
        t0 = time.perf_counter()
        with Engine.open("local", workers=w) as eng:
            out[f"cluster{w}_start_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            render_dataset(rig, warm, tmp / f"warm{w}", engine=eng)
            recover_folder(tmp / "warm", rig, tmp / f"warm{w}.csv", init="truth", engine=eng, chunk_frames=32)
            out[f"cluster{w}_warmup_s"] = time.perf_counter() - t0

            def workers_cpu(eng=eng):
                return sum(eng.client.run(_cpu_s).values())

            measure(
                f"render_dask{w}",
                lambda: render_dataset(rig, traj, tmp / f"rd{w}-{next(k)}", engine=eng),  # noqa: B023
                workers_cpu,
                w,
            )
            pd = tmp / f"pd{w}.csv"
            measure(
                f"recover_dask{w}",
                lambda: recover_folder(ds, rig, pd, init="truth", engine=eng, keep=False),  # noqa: B023
                workers_cpu,
                w,
            )
            if w == 2:
                # the scheduler's cost per task: 400 tasks that do nothing
                t = timed(lambda: list(eng.map_ordered(int, [(k,) for k in range(400)], name="noop")))
                out["scheduler_ms_per_task"] = 1e3 * t / 400
                same = (tmp / "pd2.csv").read_bytes() == (tmp / "pp.csv").read_bytes()
                out["dask2_csv_equals_pool2_csv"] = same
    for k in ("render", "recover"):
        out[f"{k}_dask_speedup_2_over_1"] = out[f"{k}_dask2_fps"] / out[f"{k}_dask1_fps"]
    # the driver's serial share on an engine, per chunk one stitch decision (from three
    # estimates), per frame one CSV line written; measured on the run's own results
    out.update(driver_cost(ds, rig, tmp))
    return out


def driver_cost(ds, rig, tmp: Path) -> dict:
    """Seconds per chunk of the stitch decision and per frame of writing a line (this process)."""
    from gridvision.encoder.batch import _stitch_rotation, recover_folder
    from gridvision.encoder.judge import Thresholds

    _, ests = recover_folder(ds, rig, tmp / "driver.csv", init="truth")
    lines = (tmp / "driver.csv").read_text().splitlines(keepends=True)[1:]
    t = np.arange(len(ests)) / 200.0
    reps = 200
    t0 = time.perf_counter()
    # the whole decision: a chunk's first frame acquired (plain grid: spin modulo 5 deg)
    acq = [
        dataclasses.replace(e, status="ambiguous", reason="plain grid acquired", spin_ambiguity_deg=5.0) for e in ests
    ]
    assert _stitch_rotation(ests[0:2], acq[2], rig, t[2], t[1], t[0], Thresholds()) is not None
    for k in range(reps):
        i = 2 + k % (len(ests) - 3)
        _stitch_rotation(ests[i - 2 : i], acq[i], rig, t[i], t[i - 1], t[i - 2], Thresholds())
    decide_s = (time.perf_counter() - t0) / reps
    big = lines * max(1, 100_000 // len(lines))
    with open(tmp / "write.csv", "w", newline="") as fh:
        t0 = time.perf_counter()
        for line in big:
            fh.write(line)
        fh.flush()
        os.fsync(fh.fileno())
        write_s = (time.perf_counter() - t0) / len(big)
    return {
        "driver_decision_s_per_chunk": decide_s,
        "driver_write_s_per_frame": write_s,
        "driver_frames_per_s": 1.0 / (write_s + decide_s / 2000),
        "bytes_per_row": len("".join(lines)) / len(lines),
    }


# --------------------------------------------------------------------------- memory


def memory_recover(n: int) -> dict:
    import tracemalloc

    from gridvision.core import conventions as cv
    from gridvision.encoder.batch import recover_folder
    from gridvision.io import files as gio
    from gridvision.io.sources import FrameSet, SensorSource
    from gridvision.motion.trajectory import random_cone
    from gridvision.render import RigRenderer
    from gridvision.rig.spec import preset, with_sensor_noise
    from gridvision.rig.window import Window
    from gridvision.tools.cluster import Engine

    rig = with_sensor_noise(preset("patent-dual"))
    R = random_cone(1, 20.0, seed=2).R_stator_from_rotor[0]
    tmp = Path(tempfile.mkdtemp(prefix="gv-mem-"))
    try:
        r = RigRenderer(rig)
        sources = {}
        for name, img in r.render(R[None], frame_index=0).items():
            (tmp / name).mkdir()
            gio.write_frame(tmp / name / "000000.png", img)
            sources[name] = SensorSource(
                name, "files", tmp / name, files=RepeatedFiles(tmp / name / "000000.png", n), pattern="000000.png"
            )
        r.close()
        fs = FrameSet(
            root=None,
            frames=np.arange(n),
            paths={},
            windows={c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras},
            t_s=np.arange(n) / 482.0,
            truth_R=None,
            sources=sources,
        )
        q = ",".join(f"{x:.12f}" for x in cv.quat_wxyz_from_matrix(R))
        with Engine.open("local", workers=2) as eng:
            tracemalloc.start()
            t0 = time.perf_counter()
            s, res = recover_folder(
                None, rig, tmp / "poses.csv", init=q, start_at_rest=True, frames=fs, engine=eng, keep=False
            )
            seconds = time.perf_counter() - t0
            _, traced = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            workers = _worker_peaks_mb(eng)
        lines = sum(1 for _ in open(tmp / "poses.csv")) - 1
        return {
            "frames": n,
            "rows_written": lines,
            "counts": s.counts,
            "seconds": seconds,
            "fps": n / seconds,
            "driver_peak_rss_mb": _peak_rss_mb(),
            "driver_traced_peak_mb": traced / 2**20,
            "worker_peak_rss_mb": workers,
            "csv_mb": (tmp / "poses.csv").stat().st_size / 2**20,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def memory_folder(counts: list[int]) -> list[dict]:
    """Peak memory of ``gridvision recover`` from its process start, on a real folder of N numbered
    frames per sensor (hard links to one rendered frame, so the folder costs no disk): what a user
    pointing the command at a long recording meets, listing, reading and writing included.  One
    process (``--scheduler none``); the peak is the child's ``ru_maxrss`` (RUSAGE_CHILDREN)."""
    import resource

    from gridvision.core import conventions as cv
    from gridvision.io import files as gio
    from gridvision.motion.trajectory import random_cone
    from gridvision.render import RigRenderer
    from gridvision.rig.spec import preset, with_sensor_noise

    rig = with_sensor_noise(preset("patent-dual"))
    R = random_cone(1, 20.0, seed=2).R_stator_from_rotor[0]
    q = ",".join(f"{x:.12f}" for x in cv.quat_wxyz_from_matrix(R))
    rows = []
    for n in counts:
        tmp = Path(tempfile.mkdtemp(prefix="gv-memfolder-"))
        try:
            r = RigRenderer(rig)
            for name, img in r.render(R[None], frame_index=0).items():
                (tmp / "rec" / name).mkdir(parents=True)
                first = tmp / "rec" / name / "000000.png"
                gio.write_frame(first, img)
                src = first
                for k in range(1, n):
                    dst = tmp / "rec" / name / f"{k:06d}.png"
                    if k % 50_000 == 0:  # a file system's limit on links to one file (ext4: 65,000)
                        shutil.copyfile(first, dst)
                        src = dst
                    else:
                        os.link(src, dst)
            r.close()
            cmd = [
                sys.executable,
                "-m",
                "gridvision",
                "recover",
                str(tmp / "rec"),
                "--rig",
                "patent-dual",
                "--out",
                str(tmp / "poses.csv"),
                "--init",
                q,
                "--start-at-rest",
                "--fps",
                "482",
                "--scheduler",
                "none",
                "--no-progress",
            ]
            t0 = time.perf_counter()
            before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
            done = subprocess.run(cmd, capture_output=True, text=True)
            seconds = time.perf_counter() - t0
            peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
            if done.returncode != 0:
                raise RuntimeError(done.stderr.strip())
            lines = sum(1 for _ in open(tmp / "poses.csv")) - 1
            rows.append(
                {
                    "frames": n,
                    "rows_written": lines,
                    "seconds": seconds,
                    "peak_rss_mb": peak / 1024.0,
                    "peak_grew": peak > before,
                }
            )
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    # growth per frame between the smallest and the largest folder
    if len(rows) > 1:
        a = rows[0]
        for r_ in rows:
            r_["kb_per_frame_vs_smallest"] = (
                (r_["peak_rss_mb"] - a["peak_rss_mb"]) * 1024.0 / max(r_["frames"] - a["frames"], 1)
            )
    return rows


def memory_sweep(n: int) -> dict:
    import tracemalloc

    from gridvision.tools.cluster import Engine
    from gridvision.tools.sweep import load_sweep, run_sweep

    tmp = Path(tempfile.mkdtemp(prefix="gv-sweep-"))
    try:
        (tmp / "s.toml").write_text(f"""[sweep]
name = "memory-{n}"
rig = "patent-single"
mode = "random"
samples = {n}
suites = ["lock"]
lock_frames = 2
lock_speeds_deg_s = [360.0]
[parameters]
"sensor.focal_length_mm" = {{ min = 6.0, max = 8.0 }}
"noise.read_noise_dn" = {{ min = 0.5, max = 4.0 }}
""")
        spec = load_sweep(tmp / "s.toml")
        with Engine.open("local", workers=2) as eng:
            tracemalloc.start()
            t0 = time.perf_counter()
            s = run_sweep(spec, tmp / "out", eng)
            seconds = time.perf_counter() - t0
            _, traced = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            workers = _worker_peaks_mb(eng)
        return {
            "points": s.points,
            "ran": s.ran,
            "front": s.front,
            "seconds": seconds,
            "points_per_s": s.points / seconds,
            "driver_peak_rss_mb": _peak_rss_mb(),
            "driver_traced_peak_mb": traced / 2**20,
            "worker_peak_rss_mb": workers,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _in_fresh_process(kind: str, n: int) -> dict:
    out = subprocess.run([sys.executable, __file__, kind, str(n)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _mbs(values) -> str:
    return ", ".join(f"{x:.0f}" for x in values)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("what", nargs="?", default="all", choices=("all", "memory-recover", "memory-sweep", "memory-folder"))
    p.add_argument("n", nargs="?", type=int, default=None)
    p.add_argument("more", nargs="*", type=int, help="memory-folder: further frame counts")
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--memory-frames", type=int, default=100_000)
    p.add_argument("--sweep-points", type=int, default=1000)
    p.add_argument("--skip-memory", action="store_true")
    p.add_argument("--repeat", type=int, default=1, help="best of this many runs per throughput figure")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.what == "memory-recover":
        print(json.dumps(memory_recover(a.n)))
        return 0
    if a.what == "memory-sweep":
        print(json.dumps(memory_sweep(a.n)))
        return 0
    if a.what == "memory-folder":
        rows = memory_folder([a.n, *a.more])
        for r in rows:
            grow = r.get("kb_per_frame_vs_smallest")
            print(
                f"{r['frames']:>7} frames: peak {r['peak_rss_mb']:.0f} MB from process start, "
                f"{r['seconds']:.1f} s, {r['rows_written']} rows"
                + ("" if grow is None else f", {grow:.2f} kB/frame over the smallest")
            )
        print(json.dumps(rows))
        return 0
    result = {"cpus": len(os.sched_getaffinity(0)), "load_average_at_start": os.getloadavg()}
    tmp = Path(tempfile.mkdtemp(prefix="gv-scaling-"))
    try:
        result["throughput"] = throughput(a.frames, tmp, a.repeat)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    t = result["throughput"]
    print(
        f"{t['frames']} frames x {t['sensors']} sensors, {result['cpus']} CPUs (load average at the start "
        f"{result['load_average_at_start'][0]:.1f}: other work on the machine slows every figure)"
    )
    for k in ("render", "recover"):
        print(
            f"  {k:7s} fps (share of its cores each got, load average): "
            + "; ".join(
                f"{label} {t[f'{k}_{key}_fps']:.0f} ({t[f'{k}_{key}_cpu_share']:.0%}, {t[f'{k}_{key}_load']:.1f})"
                for key, label in (
                    ("one_process", "one process"),
                    ("pool2", "pool of 2"),
                    ("dask1", "Dask 1 worker"),
                    ("dask2", "Dask 2 workers"),
                )
            )
            + f"; Dask 2 over 1: x{t[f'{k}_dask_speedup_2_over_1']:.2f}; per CPU second: 1 worker "
            f"{t[f'{k}_dask1_fps_per_cpu_s']:.0f}, 2 workers {t[f'{k}_dask2_fps_per_cpu_s']:.0f} frames"
        )
    print(f"  Dask 2 workers' CSV == the pool's: {t['dask2_csv_equals_pool2_csv']}")
    print(
        f"  cluster start {t['cluster1_start_s']:.1f} s (1 worker), {t['cluster2_start_s']:.1f} s (2); warm-up "
        f"{t['cluster1_warmup_s']:.1f} s / {t['cluster2_warmup_s']:.1f} s; scheduler "
        f"{t['scheduler_ms_per_task']:.2f} ms per task; driver: a stitch decision "
        f"{1e6 * t['driver_decision_s_per_chunk']:.0f} us per chunk, a line "
        f"{1e6 * t['driver_write_s_per_frame']:.2f} us ({t['bytes_per_row']:.0f} bytes) per frame: "
        f"{t['driver_frames_per_s']:,.0f} frames/s at most"
    )
    if not a.skip_memory:
        for n in sorted({a.memory_frames // 10, a.memory_frames}):
            m = result[f"memory_recover_{n}"] = _in_fresh_process("memory-recover", n)
            print(
                f"  recover {n:,} frames on 2 workers: {m['seconds']:.1f} s ({m['fps']:.0f} fps), "
                f"{m['rows_written']:,} rows; driver peak RSS {m['driver_peak_rss_mb']:.0f} MB (Python allocations "
                f"during the run {m['driver_traced_peak_mb']:.1f} MB), workers {_mbs(m['worker_peak_rss_mb'])} MB"
            )
        for n in sorted({a.sweep_points // 10, a.sweep_points}):
            m = result[f"memory_sweep_{n}"] = _in_fresh_process("memory-sweep", n)
            print(
                f"  sweep {n:,} points on 2 workers: {m['seconds']:.1f} s ({m['points_per_s']:.1f} points/s); "
                f"driver peak RSS {m['driver_peak_rss_mb']:.0f} MB (Python allocations during the run "
                f"{m['driver_traced_peak_mb']:.1f} MB), workers {_mbs(m['worker_peak_rss_mb'])} MB"
            )
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
