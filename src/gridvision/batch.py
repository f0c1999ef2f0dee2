"""Batch orientation recovery over a folder of frames (library API of ``gridvision recover``).

Input: what :func:`gridvision.sources.open_frames` finds -- the render layout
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

With ``workers > 1`` the sequence is cut into contiguous chunks tracked in parallel processes;
every chunk after the first starts with absolute acquisition, and is then stitched onto the end
of the previous chunk: of the poses the grid's symmetry allows, the one continuing the previous
chunk's motion is taken, so a plain grid tracked from a known start stays ``ok``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import conventions as cv
from . import io as gio
from .identify import spin_symmetry_deg
from .readout import frame_rate_hz
from .rig import Rig
from .sources import FrameSet, iter_frames, open_frames
from .tracking import PoseEstimate, RecoverConfig, Tracker, element_of_centre, extrapolate_pose

__all__ = ["FrameSet", "scan_folder", "folder_frames", "recover_folder", "RecoverSummary", "pose_columns",
           "parse_init"]

_OVERLAP = 3   # frames a chunk after the first tracks before its own first frame


def scan_folder(root: str | Path | None, rig: Rig, frame_rate_hz: float | None = None, **kw) -> FrameSet:
    """What a recording holds (:class:`FrameSet`): :func:`gridvision.sources.open_frames` with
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
        ``sensor_paths``, ``timestamps_csv``, ``windows``, ``check`` of :func:`~gridvision.sources.open_frames`.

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
        return cv.matrix_from_quat_wxyz(q)
    except ValueError:
        raise ValueError(f"--init {text!r}: expected truth, absolute or a quaternion w,x,y,z") from None


def folder_frames(rig: Rig, fs: FrameSet, lo: int = 0, hi: int | None = None):
    """The frames ``lo..hi`` of a recording as :class:`gridvision.sequence.Frame`
    (:func:`gridvision.sources.iter_frames`: a missing or unreadable frame is a problem naming its
    file; the frame keeps the other sensors)."""
    return iter_frames(rig, fs, lo, hi)


def _track_chunk(args):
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
    for step in drive(folder_frames(rig, fs, lo, hi), {"recover": tracker},
                      fresh=(lambda _: Tracker(rig, config)) if each else None):
        if bar is not None:
            bar.update(1)
        out.append(step.estimates["recover"])
    if bar is not None:
        bar.close()
    return out[skip:]


def _stitch(prev: list, chunk: list, rig: Rig, times: np.ndarray, t_prev: float, t_prev2: float,
            thresholds) -> list:
    """Carry the previous chunk's identity across a chunk boundary (see module docstring).

    Only when continuity settles it as the tracker would: the first frame of ``chunk`` was
    acquired with its spin known modulo the grid's symmetry, the previous chunk ended ``ok``,
    and the rated speed over the gap cannot reach another symmetric copy.  Then the copy
    nearest the last ok pose is taken, and the chunk's frames are ``ok`` up to the first frame
    whose step did not itself keep the identity.
    """
    import dataclasses

    if not prev or not chunk or prev[-1].status != "ok" or chunk[0].R_stator_from_rotor is None:
        return chunk
    if chunk[0].status != "ambiguous" or not any(k in chunk[0].reason
                                                 for k in ("plain grid acquired", "line codes read")):
        return chunk
    from .judge import motion_allowance_rad

    sym_deg = min(spin_symmetry_deg(rig.grid), chunk[0].spin_ambiguity_deg or 360.0)
    sym = np.deg2rad(sym_deg)
    n = int(round(2 * np.pi / sym))
    R_prev = prev[-1].R_stator_from_rotor
    dt = max(float(times[0]) - t_prev, 0.0)
    have_v = len(prev) >= 2 and prev[-2].status == "ok" and t_prev > t_prev2
    dt12 = t_prev - t_prev2 if have_v else 0.0
    hist = [(t_prev2, prev[-2].R_stator_from_rotor), (t_prev, R_prev)] if have_v else [(t_prev, R_prev)]
    R_pred = extrapolate_pose(hist, float(times[0]))
    R0 = chunk[0].R_stator_from_rotor
    cands = [R0 @ cv.matrix_from_rotvec([m * sym, 0.0, 0.0]) for m in range(n)]
    ang = [float(cv.angle_between_rotations(R, R_pred)) for R in cands]
    m = int(np.argmin(ang))
    reach = motion_allowance_rad(dt, np.deg2rad(rig.rated_speed_deg_s), np.deg2rad(rig.rated_accel_deg_s2),
                                 have_v, thresholds, dt12)
    if not reach + ang[m] < sym:
        return chunk
    S = cv.matrix_from_rotvec([m * sym, 0.0, 0.0])
    out = list(chunk)
    for i, est in enumerate(out):
        if est.status != "ambiguous" or est.R_stator_from_rotor is None:
            break
        if i > 0 and not (est.evidence is not None and est.evidence.continuous):
            break
        R = est.R_stator_from_rotor @ S
        out[i] = dataclasses.replace(est, R_stator_from_rotor=R, status="ok", reason="", spin_ambiguity_deg=0.0,
                                     identity="continuity",
                                     elements={c.name: element_of_centre(rig, c, R) for c in rig.cameras
                                               if c.name in est.elements})
    return out


@dataclass(frozen=True)
class RecoverSummary:
    """What a :func:`recover_folder` run did: the CSV written, frames, counts per status, seconds."""
    out_csv: Path
    frames: int
    counts: dict
    seconds: float


def pose_columns(rig: Rig) -> list[str]:
    """The poses CSV's columns for ``rig`` (every column and unit in ``docs/schema.md``)."""
    cols = ["frame", "t_s", "status", "reason", *gio.TRUTH_COLUMNS[2:15], "protection_deg", "residual_px",
            "std_x_deg", "std_y_deg", "std_z_deg", "spin_ambiguity_deg", "solver", "identity"]
    for c in rig.cameras:
        cols += [f"points_{c.name}", f"nodes_{c.name}", f"window_{c.name}", f"element_{c.name}",
                 f"readout_fps_{c.name}"]
    return cols


def _row(rig: Rig, frame: int, t: float, est: PoseEstimate) -> dict:
    row = {"frame": frame, "t_s": f"{t:.9g}", "status": est.status, "reason": est.reason,
           "residual_px": "" if not np.isfinite(est.residual_px) else f"{est.residual_px:.4f}",
           "spin_ambiguity_deg": f"{est.spin_ambiguity_deg:g}", "solver": est.solver, "identity": est.identity,
           "protection_deg": f"{est.protection_deg:.6f}" if np.isfinite(est.protection_deg) else ""}
    if est.R_stator_from_rotor is not None:
        r = gio.truth_rows(np.array([t]), est.R_stator_from_rotor[None])[0]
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


def recover_folder(root: str | Path, rig: Rig, out_csv: str | Path, *, init: str = "absolute",
                   start_at_rest: bool = False,
                   config: RecoverConfig | None = None, workers: int = 1, progress: bool = False,
                   frame_rate_hz: float | None = None,
                   frames: FrameSet | None = None) -> tuple[RecoverSummary, list[PoseEstimate]]:
    """Recover every frame under ``root``; write ``out_csv`` atomically; return the estimates.

    ``init``: see :func:`parse_init`; with ``truth`` the tracker also starts from the truth's
    angular velocity at the first frame.  ``start_at_rest``: a given start is a joint at rest
    (zero velocity; see :class:`gridvision.tracking.Tracker`).  ``frames``: the recording as
    :func:`gridvision.sources.open_frames` found it (videos, other names, ``--window``,
    ``--timestamps``); without it, :func:`scan_folder` of ``root`` at ``frame_rate_hz``.
    """
    import time

    t0 = time.perf_counter()
    config = config or RecoverConfig()
    fs = frames if frames is not None else scan_folder(root, rig, frame_rate_hz)
    init_R = parse_init(init, fs)
    init_w = None
    if init_R is not None and start_at_rest:
        init_w = np.zeros(3)
    elif init == "truth":
        # the truth's state at the first frame: its pose and its angular velocity
        from .sequence import truth_velocity

        init_w = truth_velocity(fs.truth_R, fs.t_s)
    n = len(fs.frames)
    workers = max(1, min(workers, n // 8 or 1))
    bounds = np.linspace(0, n, workers + 1).astype(int)
    jobs = [(rig, config, fs, int(bounds[c]), int(bounds[c + 1]), init_R if c == 0 else None,
             progress and workers == 1, init == "each", init_w if c == 0 else None) for c in range(workers)]
    if workers == 1:
        chunks = [_track_chunk(jobs[0])]
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            chunks = pool.map(_track_chunk, jobs)
    results: list[PoseEstimate] = []
    for c, ch in enumerate(chunks):
        lo = int(bounds[c])
        results.extend(ch if init == "each" else
                       _stitch(results, ch, rig, fs.t_s[lo:], float(fs.t_s[lo - 1]) if lo else 0.0,
                               float(fs.t_s[lo - 2]) if lo > 1 else 0.0, config.thresholds))
    rows = [_row(rig, int(f), float(t), e) for f, t, e in zip(fs.frames, fs.t_s, results)]
    out_csv = Path(out_csv)
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    gio.atomic_write_text(out_csv, gio.csv_text(rows, pose_columns(rig)))
    counts = {s: sum(e.status == s for e in results) for s in ("ok", "ambiguous", "lost", "bad-image")}
    if progress:
        print(f"recovered {n} frames: " + ", ".join(f"{v} {k}" for k, v in counts.items()),
              file=sys.stderr)
    return RecoverSummary(out_csv, n, counts, time.perf_counter() - t0), results
