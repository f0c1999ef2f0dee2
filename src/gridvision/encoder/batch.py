"""Batch orientation recovery over a folder of frames (library API of ``gridvision recover``).

Input: what :func:`gridvision.io.sources.open_frames` finds -- the render layout
``DIR/<sensor>/<frame:06d>.png``, or any camera's frames: numbered PNG, TIFF, JPEG or BMP files
per sensor, a video or a multi-page TIFF per sensor, mapped to the rig's sensors by name or by
``--sensor NAME=PATH``; ``DIR/dataset.json`` (windows, frame rate) and ``DIR/truth.csv``
(timestamps, ``--init truth``) are used when present; frames that gridvision did not render need
only the images and the rig file (``--fps`` or ``--timestamps`` for their times, ``--window``
for frames of a readout window).

Output: one CSV row per frame, in frame order, written atomically (``docs/schema.md``).  A
missing, unreadable or wrong-sized frame is reported with its path in the row's ``reason`` and
the run goes on (the other sensor still recovers the pose; with no usable frame the row is
``bad-image``).

With ``workers > 1`` the sequence is cut into contiguous chunks (at most :data:`CHUNK_FRAMES`
frames, at least one per process) tracked in parallel processes and written as they come back;
every chunk after the first starts with absolute acquisition, and is then stitched onto the end
of the previous chunk: of the poses the grid's symmetry allows, the one continuing the previous
chunk's motion is taken, so a plain grid tracked from a known start stays ``ok``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import conventions as cv
from ..io import files as gio
from ..io.sources import FrameSet, iter_frames, open_frames
from ..rig.readout import frame_rate_hz
from ..rig.spec import Rig
from .identify import spin_symmetry_deg
from .tracking import PoseEstimate, RecoverConfig, Tracker, element_of_centre, extrapolate_pose

__all__ = [
    "FrameSet",
    "scan_folder",
    "folder_frames",
    "recover_folder",
    "RecoverSummary",
    "pose_columns",
    "parse_init",
    "CHUNK_FRAMES",
    "pose_row",
]

_OVERLAP = 3  # frames a chunk after the first tracks before its own first frame

#: frames per chunk of a run on an engine (:mod:`gridvision.tools.cluster`): about 2 s of tracking on
#: one core, long against the scheduler's few milliseconds per task, short enough that a worker
#: lost mid-chunk costs little and that the chunks in flight stay small in memory
CHUNK_FRAMES = 2000

#: in a worker process of a parallel run: the queue its chunk reports each finished frame to
#: (set by the pool's initializer, :func:`_init_worker`), so the parent draws one progress bar
_progress_queue = None


def _init_worker(queue) -> None:
    """Pool initializer of a parallel :func:`recover_folder`: keep the parent's progress queue;
    leave Ctrl-C to the parent."""
    global _progress_queue
    from ..core.interrupt import ignore_sigint

    ignore_sigint()
    _progress_queue = queue


def scan_folder(root: str | Path | None, rig: Rig, frame_rate_hz: float | None = None, **kw) -> FrameSet:
    """What a recording holds (:class:`FrameSet`): :func:`gridvision.io.sources.open_frames` with
    ``fps=frame_rate_hz``.

    Parameters
    ----------
    root : str or Path
        ``DIR/<sensor>/`` (numbered frame files) or ``DIR/<sensor>.avi|.tif|...`` per sensor of
        ``rig``; ``dataset.json`` (windows, frame rate) and ``truth.csv`` (timestamps, truth) are
        used when present.
    rig : Rig
    frame_rate_hz : float, optional
        Frame rate (Hz) for timestamps when the folder has neither file.
    **kw
        ``sensor_paths``, ``timestamps_csv``, ``windows``, ``check`` of :func:`~gridvision.io.sources.open_frames`.

    Raises FileNotFoundError (no folder, no frames) or ValueError (a bad dataset.json or
    truth.csv, naming the file and the key or row; a first frame of the wrong size).
    """
    return open_frames(root, rig, fps=frame_rate_hz, **kw)


def parse_init(text: str, fs: FrameSet) -> np.ndarray | None:
    """``truth`` (frame 0 of truth.csv), ``absolute`` or ``each`` (None: acquire), or ``w,x,y,z``."""
    if text in ("absolute", "each"):
        return None
    if text == "truth":
        if fs.truth_R is None:
            where = fs.root / "truth.csv" if fs.root is not None else "DIR/truth.csv"
            raise FileNotFoundError(f"{where}: --init truth needs a truth file covering every frame")
        return fs.truth_R[0]
    try:
        q = np.array([float(x) for x in text.split(",")])
        if q.shape != (4,):
            raise ValueError
    except ValueError:
        raise ValueError(f"--init {text!r}: expected truth, absolute or a quaternion w,x,y,z") from None
    from ..core.config import check_quaternions

    # a quaternion far from unit norm is a typing error, not a rotation: refused, not normalised
    check_quaternions(q[None], lambda i: f"--init {text}")
    return cv.matrix_from_quat_wxyz(q)


def start_state(init: str, fs: FrameSet, start_at_rest: bool = False) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The tracker's start for ``--init`` (:func:`parse_init`): (R_stator_from_rotor or None,
    angular velocity rad/s or None).  ``truth`` also gives the truth's velocity at the first
    frame; ``start_at_rest`` says a given start is at rest (zero velocity)."""
    init_R = parse_init(init, fs)
    if init_R is not None and start_at_rest:
        return init_R, np.zeros(3)
    if init == "truth":
        from ..motion.trajectory import truth_velocity

        return init_R, truth_velocity(fs.truth_R, fs.t_s)
    return init_R, None


def folder_frames(rig: Rig, fs: FrameSet, lo: int = 0, hi: int | None = None):
    """The frames ``lo..hi`` of a recording as :class:`gridvision.io.Frame`
    (:func:`gridvision.io.sources.iter_frames`: a missing or unreadable frame is a problem naming its
    file; the frame keeps the other sensors)."""
    return iter_frames(rig, fs, lo, hi)


def _track_chunk(args):
    """The estimates of one chunk's frames, as a list (what a worker sends back)."""
    return [e for part in _track_chunk_parts(args, None) for e in part]


def _track_chunk_parts(args, part_frames: int | None):
    """One chunk's estimates, ``part_frames`` at a time (all at once for None), from one tracker:
    the in-process run writes each part as it comes, so its memory does not grow with the
    recording."""
    from .sequence import drive

    rig, config, fs, lo, hi, init_R, progress, each, init_w = args
    tracker = Tracker(rig, config, init_R=init_R, init_w_rad_s=init_w)
    skip = 0
    if lo > 0 and not each:
        # start a few frames early, so that the chunk's first frames are tracked with a velocity
        # history (the stitch then judges continuity as one tracker would); those are dropped
        skip = min(_OVERLAP, lo)
        lo -= skip
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=hi - lo, unit="frame", file=sys.stderr, disable=None)
    out = []
    # a frame with no usable image is bad-image and tracking coasts (the next frame's search
    # radius grows with the time since the last estimate); --init each acquires every frame
    for step in drive(
        folder_frames(rig, fs, lo, hi), {"recover": tracker}, fresh=(lambda _: Tracker(rig, config)) if each else None
    ):
        if bar is not None:
            bar.update(1)
        if _progress_queue is not None and skip <= 0:
            _progress_queue.put(1)
        if skip > 0:  # the overlap's frames: tracked for their history, not returned
            skip -= 1
            continue
        out.append(step.estimates["recover"])
        if part_frames is not None and len(out) >= part_frames:
            yield out
            out = []
    if bar is not None:
        bar.close()
    if out or part_frames is None:
        yield out


def _stitch(prev: list, chunk: list, rig: Rig, times: np.ndarray, t_prev: float, t_prev2: float, thresholds) -> list:
    """Carry the previous chunk's identity across a chunk boundary (see module docstring).

    Only when continuity settles it as the tracker would: the first frame of ``chunk`` was
    acquired with its spin known modulo the grid's symmetry, the previous chunk ended ``ok``,
    and the rated speed over the gap cannot reach another symmetric copy.  Then the copy
    nearest the last ok pose is taken, and the chunk's frames are ``ok`` up to the first frame
    whose step did not itself keep the identity.
    """
    S = _stitch_rotation(
        prev, chunk[0] if chunk else None, rig, float(times[0]) if len(times) else 0.0, t_prev, t_prev2, thresholds
    )
    if S is None:
        return chunk
    m = _stitch_prefix(chunk)
    return [_stitched(e, S, rig) for e in chunk[:m]] + list(chunk[m:])


def _stitch_rotation(
    prev: list, first, rig: Rig, t_first: float, t_prev: float, t_prev2: float, thresholds
) -> np.ndarray | None:
    """The spin ``S`` (3, 3) that carries the previous chunk's identity onto a chunk whose first
    estimate is ``first`` (at ``t_first`` s), from the last two estimates ``prev`` (at
    ``t_prev2``, ``t_prev``); None when continuity does not settle it (:func:`_stitch`)."""
    if not prev or first is None or prev[-1].status != "ok" or first.R_stator_from_rotor is None:
        return None
    if first.status != "ambiguous" or not any(k in first.reason for k in ("plain grid acquired", "line codes read")):
        return None
    from .judge import motion_allowance_rad

    sym_deg = min(spin_symmetry_deg(rig.grid), first.spin_ambiguity_deg or 360.0)
    sym = np.deg2rad(sym_deg)
    n = int(round(2 * np.pi / sym))
    R_prev = prev[-1].R_stator_from_rotor
    dt = max(t_first - t_prev, 0.0)
    have_v = len(prev) >= 2 and prev[-2].status == "ok" and t_prev > t_prev2
    dt12 = t_prev - t_prev2 if have_v else 0.0
    hist = [(t_prev2, prev[-2].R_stator_from_rotor), (t_prev, R_prev)] if have_v else [(t_prev, R_prev)]
    R_pred = extrapolate_pose(hist, t_first)
    R0 = first.R_stator_from_rotor
    cands = [R0 @ cv.matrix_from_rotvec([m * sym, 0.0, 0.0]) for m in range(n)]
    ang = [float(cv.angle_between_rotations(R, R_pred)) for R in cands]
    m = int(np.argmin(ang))
    reach = motion_allowance_rad(
        dt, np.deg2rad(rig.rated_speed_deg_s), np.deg2rad(rig.rated_accel_deg_s2), have_v, thresholds, dt12
    )
    if not reach + ang[m] < sym:
        return None
    return cv.matrix_from_rotvec([m * sym, 0.0, 0.0])


def _stitch_prefix(chunk: list) -> int:
    """How many leading estimates of ``chunk`` a stitch turns ``ok``: up to the first that is
    not ambiguous or whose step did not itself keep the identity."""
    for i, est in enumerate(chunk):
        if est.status != "ambiguous" or est.R_stator_from_rotor is None:
            return i
        if i > 0 and not (est.evidence is not None and est.evidence.continuous):
            return i
    return len(chunk)


def _stitched(est: PoseEstimate, S: np.ndarray, rig: Rig) -> PoseEstimate:
    """``est`` with its spin turned by ``S`` and its identity settled by continuity."""
    import dataclasses

    R = est.R_stator_from_rotor @ S
    return dataclasses.replace(
        est,
        R_stator_from_rotor=R,
        status="ok",
        reason="",
        spin_ambiguity_deg=0.0,
        symmetry="",
        identity="continuity",
        elements={c.name: element_of_centre(rig, c, R) for c in rig.cameras if c.name in est.elements},
    )


@dataclass(frozen=True)
class RecoverSummary:
    """What a :func:`recover_folder` run did: the CSV written, frames, counts per status, seconds."""

    out_csv: Path
    frames: int
    counts: dict
    seconds: float


def pose_columns(rig: Rig) -> list[str]:
    """The poses CSV's columns for ``rig`` (every column and unit in ``docs/schema.md``)."""
    cols = [
        "frame",
        "t_s",
        "status",
        "reason",
        *gio.TRUTH_COLUMNS[2:15],
        "protection_deg",
        "residual_px",
        "std_x_deg",
        "std_y_deg",
        "std_z_deg",
        "spin_ambiguity_deg",
        "symmetry",
        "solver",
        "identity",
        "refine",
        "refine_shift_deg",
    ]
    for c in rig.cameras:
        cols += [
            f"points_{c.name}",
            f"nodes_{c.name}",
            f"window_{c.name}",
            f"element_{c.name}",
            f"readout_fps_{c.name}",
        ]
    return cols


def _row(rig: Rig, frame: int, t: float, est: PoseEstimate, pose: dict | None = None) -> dict:
    """One poses-CSV row; ``pose``: this estimate's :func:`gridvision.io.truth_rows` row when the
    caller converted a chunk's rotations at once (a rotation at a time costs about 0.6 ms)."""
    row = {
        "frame": frame,
        "t_s": f"{t:.9g}",
        "status": est.status,
        "reason": est.reason,
        "residual_px": "" if not np.isfinite(est.residual_px) else f"{est.residual_px:.4f}",
        "spin_ambiguity_deg": f"{est.spin_ambiguity_deg:g}",
        "symmetry": est.symmetry,
        "solver": est.solver,
        "identity": est.identity,
        "refine": est.refine,
        "refine_shift_deg": f"{est.refine_shift_deg:.7f}" if np.isfinite(est.refine_shift_deg) else "",
        "protection_deg": f"{est.protection_deg:.6f}" if np.isfinite(est.protection_deg) else "",
    }
    if est.R_stator_from_rotor is not None:
        r = pose if pose is not None else gio.truth_rows(np.array([t]), est.R_stator_from_rotor[None])[0]
        for k in gio.TRUTH_COLUMNS[2:15]:
            row[k] = r[k]
        for k, v in zip(("std_x_deg", "std_y_deg", "std_z_deg"), est.std_deg):
            row[k] = f"{v:.6f}"
    for c in rig.cameras:
        w = est.windows.get(c.name)
        row[f"points_{c.name}"] = est.points.get(c.name, 0)
        row[f"nodes_{c.name}"] = est.nodes.get(c.name, 0)
        row[f"window_{c.name}"] = str(w) if w else ""
        el = est.elements.get(c.name)
        row[f"element_{c.name}"] = f"{el[0]}:{el[1]}" if el else ""
        row[f"readout_fps_{c.name}"] = f"{frame_rate_hz(c.spec, w):.1f}" if w else ""
    return row


def pose_row(rig: Rig, frame: int, t: float, est: PoseEstimate, pose: dict | None = None) -> dict:
    """One poses-CSV row (:func:`pose_columns`) of an estimate (``gridvision live``'s output file)."""
    return _row(rig, frame, t, est, pose)


def _format_lines(rig: Rig, fs: FrameSet, lo: int, ests: list) -> list[str]:
    """The poses-CSV lines of ``ests`` (frames ``lo``, ``lo + 1``, ...), as the CSV writer writes
    them; the rotations are converted at once (one at a time costs about 0.6 ms a frame)."""
    import csv
    import io

    Rs = [e.R_stator_from_rotor for e in ests if e.R_stator_from_rotor is not None]
    poses = iter(gio.truth_rows(np.zeros(len(Rs)), np.array(Rs)) if Rs else ())
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=pose_columns(rig), lineterminator="\n")
    out = []
    for k, e in enumerate(ests, lo):
        pose = next(poses) if e.R_stator_from_rotor is not None else None
        w.writerow(_row(rig, int(fs.frames[k]), float(fs.t_s[k]), e, pose))
        out.append(buf.getvalue())
        buf.seek(0)
        buf.truncate()
    return out


@dataclass(frozen=True)
class _Finished:
    """A chunk stitched and formatted on an engine's worker: its CSV lines, its status counts and,
    when asked for, its estimates."""

    lines: list
    counts: dict
    estimates: list | None


def _track_on_worker(rig: Rig, config: RecoverConfig, fs: FrameSet, args: tuple) -> list:
    """:func:`_track_chunk` on an engine's worker (``args``: a job without its rig, settings and
    recording, which the engine sends once)."""
    return _track_chunk((rig, config, fs, *args))


def _chunk_head(ests: list) -> tuple:
    """What the stitch of the next boundary needs of a tracked chunk: (first estimate, length of
    the prefix a stitch would turn ok, last two estimates, length)."""
    return ests[0] if ests else None, _stitch_prefix(ests), list(ests[-2:]), len(ests)


def _finish_chunk(rig: Rig, fs: FrameSet, ests: list, lo: int, S, keep: bool) -> _Finished:
    """A tracked chunk (frames ``lo``...) with the spin ``S`` applied to its stitchable prefix
    (None: as tracked), formatted as CSV lines."""
    if S is not None:
        m = _stitch_prefix(ests)
        ests = [_stitched(e, S, rig) for e in ests[:m]] + list(ests[m:])
    counts: dict = {}
    for e in ests:
        counts[e.status] = counts.get(e.status, 0) + 1
    return _Finished(_format_lines(rig, fs, lo, ests), counts, ests if keep else None)


def _engine_chunks(
    engine, rig: Rig, config: RecoverConfig, fs: FrameSet, jobs: list, bounds: np.ndarray, each: bool, keep: bool
):
    """The chunks of ``jobs`` tracked, stitched and formatted on ``engine``, as :class:`_Finished`
    in frame order.

    The recording, rig and settings go to the engine once.  Per chunk this process fetches only
    a head (:func:`_chunk_head`: three estimates), decides the stitch from the previous chunk's
    tail (:func:`_stitch_rotation`, microseconds) and has the worker that holds the chunk apply
    it and format the rows (:func:`_finish_chunk`), so what stays serial here is writing the
    lines (README "Scaling out").  The next chunk's finishing runs while this one is written.
    """
    from ..io.sources import absolute_frame_set

    # a worker runs in a directory of its own: it gets the recording's paths made absolute here
    shared = [engine.share(x, name="recover-shared") for x in (rig, config, absolute_frame_set(fs))]
    tracked = [engine.submit(_track_on_worker, *shared, j[3:], name="recover-chunk") for j in jobs]
    heads = [engine.submit(_chunk_head, t, name="recover-head") for t in tracked]
    bar = engine.progress_bar(tracked, "recover")
    finished, tail = [], []
    try:
        for c in range(len(jobs)):
            lo = int(bounds[c])
            first, m, last, length = engine.get(heads[c])
            S = None
            if not each:
                S = _stitch_rotation(
                    tail,
                    first,
                    rig,
                    float(fs.t_s[lo]),
                    float(fs.t_s[lo - 1]) if lo else 0.0,
                    float(fs.t_s[lo - 2]) if lo > 1 else 0.0,
                    config.thresholds,
                )
            finished.append(
                engine.submit(_finish_chunk, shared[0], shared[2], tracked[c], lo, S, keep, name="recover-rows")
            )
            if S is not None:
                last = [_stitched(e, S, rig) if length - len(last) + i < m else e for i, e in enumerate(last)]
            tail = (tail + last)[-2:]
            engine.drop(heads[c], tracked[c])
            heads[c] = tracked[c] = None
            if c > 0:
                yield engine.get(finished[c - 1])
                engine.drop(finished[c - 1])
                finished[c - 1] = None
        if finished:
            yield engine.get(finished[-1])
    finally:
        # what is still held was not needed (an error, an interrupt): stop it; the shared
        # inputs are only let go (cancelling them would reach tasks already let go)
        engine.drop(*(h for h in (*tracked, *heads, *finished) if h is not None), cancel=True)
        engine.drop(*shared)
        if bar is not None:
            bar.wait()


def _track_parallel(jobs: list, workers: int, bar_total: int):
    """:func:`_track_chunk` of every job in ``workers`` spawned processes, yielded in job order as
    each comes back (a chunk is written and let go while later ones are tracked); with
    ``bar_total`` > 0 one progress bar (frames, on stderr) fed by the workers' queue."""
    import multiprocessing as mp
    import queue as queue_mod

    ctx = mp.get_context("spawn")
    q = ctx.Queue() if bar_total else None
    if q is not None:
        from tqdm import tqdm

        bar_cm = tqdm(
            total=bar_total, unit="frame", file=sys.stderr, disable=None, desc=f"recover ({workers} processes)"
        )
    else:
        import contextlib

        bar_cm = contextlib.nullcontext()

    def drain(bar, timeout=None):
        """Move what the workers' queue feeders carry onto the bar."""
        try:
            while True:
                bar.update(q.get(timeout=timeout) if timeout else q.get_nowait())
        except queue_mod.Empty:
            pass

    with bar_cm as bar, ctx.Pool(workers, initializer=_init_worker, initargs=(q,)) as pool:
        results = pool.imap(_track_chunk, jobs)
        for _ in jobs:
            while True:
                try:
                    got = results.next(timeout=0.2)
                    break
                except mp.TimeoutError:
                    pass
                finally:
                    if q is not None:
                        drain(bar)
            yield got
        if q is not None:
            drain(bar, 0.1)


def recover_folder(
    root: str | Path,
    rig: Rig,
    out_csv: str | Path,
    *,
    init: str = "absolute",
    start_at_rest: bool = False,
    config: RecoverConfig | None = None,
    workers: int = 1,
    progress: bool = False,
    frame_rate_hz: float | None = None,
    frames: FrameSet | None = None,
    engine=None,
    chunk_frames: int | None = None,
    keep: bool = True,
) -> tuple[RecoverSummary, list[PoseEstimate]]:
    """Recover every frame under ``root``; write ``out_csv`` atomically; return the estimates.

    ``init``: see :func:`parse_init`; with ``truth`` the tracker also starts from the truth's
    angular velocity at the first frame.  ``start_at_rest``: a given start is a joint at rest
    (zero velocity; see :class:`gridvision.encoder.tracking.Tracker`).  ``frames``: the recording as
    :func:`gridvision.io.sources.open_frames` found it (videos, other names, ``--window``,
    ``--timestamps``); without it, :func:`scan_folder` of ``root`` at ``frame_rate_hz``.

    ``engine``: a :class:`gridvision.tools.cluster.Engine` (Dask) or :class:`gridvision.tools.cluster.InProcess`
    that tracks the chunks (``workers`` is then unused): contiguous chunks of ``chunk_frames``
    frames (default :data:`CHUNK_FRAMES`, fewer when that leaves a worker idle), stitched in
    frame order as they come back.  Rows are written as chunks arrive, so memory does not grow
    with the recording; ``keep=False`` also returns no estimates (an empty list).
    """
    import time

    t0 = time.perf_counter()
    config = config or RecoverConfig()
    fs = frames if frames is not None else scan_folder(root, rig, frame_rate_hz)
    init_R, init_w = start_state(init, fs, start_at_rest)
    n = len(fs.frames)
    if engine is not None:
        size = chunk_frames or min(CHUNK_FRAMES, -(-n // max(1, engine.workers)))
        n_chunks = max(1, min(-(-n // max(1, size)), n // 8 or 1))
    elif workers > 1:
        # chunks of CHUNK_FRAMES at most (fewer when that leaves a process idle), written as they
        # come back: the memory of a long recording does not grow with it
        size = min(CHUNK_FRAMES, -(-n // workers))
        n_chunks = max(1, min(-(-n // max(1, size)), n // 8 or 1))
    else:
        n_chunks = 1
    bounds = np.linspace(0, n, n_chunks + 1).astype(int)
    jobs = [
        (
            rig,
            config,
            fs,
            int(bounds[c]),
            int(bounds[c + 1]),
            init_R if c == 0 else None,
            progress and n_chunks == 1 and engine is None,
            init == "each",
            init_w if c == 0 else None,
        )
        for c in range(n_chunks)
    ]
    if engine is not None:
        chunks = _engine_chunks(engine, rig, config, fs, jobs, bounds, init == "each", keep)
    elif n_chunks == 1:
        # one tracker over the whole recording, its estimates written CHUNK_FRAMES at a time
        chunks = _track_chunk_parts(jobs[0], CHUNK_FRAMES)
        bounds = np.arange(0, n + CHUNK_FRAMES, CHUNK_FRAMES)
    else:
        chunks = _track_parallel(jobs, min(workers, n_chunks), n if progress else 0)
    results: list[PoseEstimate] = []
    counts = dict.fromkeys(("ok", "ambiguous", "lost", "bad-image"), 0)
    tail: list[PoseEstimate] = []  # the last two estimates: all that the stitch looks at
    out_csv = Path(out_csv)
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    with _CsvStream(out_csv, pose_columns(rig)) as out:
        for c, got in enumerate(chunks):
            lo = int(bounds[c])
            if isinstance(got, _Finished):  # stitched and formatted on the engine
                for line in got.lines:
                    out.write_line(line)
                for k, v in got.counts.items():
                    counts[k] = counts.get(k, 0) + v
                if keep:
                    results.extend(got.estimates)
                continue
            ch = got
            if init != "each" and n_chunks > 1:  # the parts of one tracker need no stitch
                ch = _stitch(
                    tail,
                    got,
                    rig,
                    fs.t_s[lo:],
                    float(fs.t_s[lo - 1]) if lo else 0.0,
                    float(fs.t_s[lo - 2]) if lo > 1 else 0.0,
                    config.thresholds,
                )
            for line, e in zip(_format_lines(rig, fs, lo, ch), ch):
                out.write_line(line)
                counts[e.status] = counts.get(e.status, 0) + 1
            if keep:
                results.extend(ch)
            tail = (tail + list(ch[-2:]))[-2:]
    return RecoverSummary(out_csv, n, counts, time.perf_counter() - t0), results


class _CsvStream:
    """A CSV written row by row to a temporary file beside ``path`` and renamed into place on a
    clean exit (readers see the old file or the whole new one; the file gets the umask's mode)."""

    def __init__(self, path: Path, columns):
        self.path, self.columns = path, list(columns)

    def __enter__(self):
        import csv
        import os
        import tempfile

        from ..core.resources import file_mode

        fd, self.tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.fchmod(fd, file_mode())
        self.fh = os.fdopen(fd, "w", newline="")
        self.writer = csv.DictWriter(self.fh, fieldnames=self.columns, lineterminator="\n")
        self.writer.writeheader()
        return self

    def write(self, row: dict) -> None:
        self.writer.writerow(row)

    def write_line(self, line: str) -> None:
        """A row already formatted (:func:`_format_lines`)."""
        self.fh.write(line)

    def __exit__(self, exc_type, exc, tb):
        import os

        try:
            if exc_type is None:
                self.fh.flush()
                os.fsync(self.fh.fileno())
            self.fh.close()
            if exc_type is None:
                os.replace(self.tmp, self.path)
        finally:
            if os.path.exists(self.tmp):
                os.unlink(self.tmp)
        return False
