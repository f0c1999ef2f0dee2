"""The tracker against the physical limit (issue 20): efficiency = RMS error / Cramér-Rao bound,
and the pixel-phase bias of the line-centre estimator.

* :func:`efficiency_case` streams a slow spin about an inclined shaft through the exact renderer
  and the :class:`gridvision.encoder.tracking.Tracker` (started from the truth, as ``bench``'s tracked
  suites are), and at every frame takes the bound (:func:`gridvision.limit.crlb`) over the
  windows the tracker actually read; the case's bound is the RMS of the per-frame bounds,
  sqrt(mean trace CRLB), and its efficiency the tracker's RMS total error over that.
* :func:`efficiency_sweep`: noise levels, blur, quarter/full window and shaft inclinations.
* :func:`line_bias_curve`: every line of the window moved across a pixel in small steps; at
  each step :func:`gridvision.encoder.extract.measure_lines` measures every site predicted at the *true*
  pose, so its ``offset_px`` is the estimator's error along the line's normal.  Binned by the
  true centre's sub-pixel phase (along the pixel axis the normal is closest to), the mean of
  those errors is the bias curve.

Used by ``benchmarks/limit.py`` and ``gridvision bench --suite limit``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import limit
from ..rig import NoiseSpec, Rig

__all__ = [
    "error_summary",
    "frames_against_bound",
    "efficiency_case",
    "limit_table",
    "limit_plot",
    "efficiency_sweep",
    "line_bias_curve",
    "ml_spread",
    "photometric_case",
    "noisy_rig",
    "rig_bound_deg",
    "SWEEP",
]


def noisy_rig(rig: Rig, read_noise_dn: float, blur_px: float, full_well_e: float = 0.0, seed: int = 1) -> Rig:
    """``rig`` with read noise (DN), shot noise (``full_well_e`` e- at full scale; 0: none) and
    Gaussian defocus ``blur_px`` (px)."""
    return dataclasses.replace(
        rig,
        noise=NoiseSpec(read_noise_dn=read_noise_dn, full_well_e=full_well_e, seed=seed),
        blur=dataclasses.replace(rig.blur, defocus_sigma_px=blur_px),
    )


def spin_trajectory(inclination_deg: float, frames: int, rate_deg_s: float = 20.0, frame_rate_hz: float = 100.0):
    """A spin at ``rate_deg_s`` about the shaft inclined ``inclination_deg`` (towards Q1 and Q2
    alike, :func:`gridvision.limit.inclined_pose`): lines sweep every sub-pixel phase."""
    from ..motion.trajectory import constant_rate

    R0 = limit.inclined_pose(inclination_deg, 3.7)
    return constant_rate(tuple(R0[:, 0]), rate_deg_s, frames / frame_rate_hz, frame_rate_hz, start=R0)


def frames_against_bound(
    rig: Rig,
    window: str,
    inclination_deg: float,
    frames: int,
    solver: str = "lsq",
    line_fit: str = "centroid",
    refine: str = "none",
):
    """Per frame of :func:`spin_trajectory`: (status, rotation-vector error (3,) rad or None,
    protection_deg, trace of the CRLB over the windows read (rad^2) or NaN).  ``line_fit``,
    ``refine``: the tracker's :class:`~gridvision.encoder.tracking.RecoverConfig` settings."""
    from ..core.conventions import rotvec_from_matrix
    from ..encoder.sequence import drive
    from ..encoder.tracking import RecoverConfig, Tracker
    from ..motion.trajectory import truth_velocity
    from ..render.frames import rendered

    traj = spin_trajectory(inclination_deg, frames)
    w0 = truth_velocity(traj.R_stator_from_rotor, traj.t_s)
    cfg = RecoverConfig(window=window, solver=solver, line_fit=line_fit, refine=refine)
    tracker = Tracker(rig, cfg, init_R=traj.R_stator_from_rotor[0], init_w_rad_s=w0)
    for step in drive(rendered(rig, traj), {"t": tracker}):
        est = step.estimates["t"]
        if est.status != "ok":
            yield est.status, None, est.protection_deg, float("nan")
            continue
        R_true = traj.R_stator_from_rotor[step.frame.index]
        yield (
            "ok",
            rotvec_from_matrix(est.R_stator_from_rotor @ R_true.T),
            est.protection_deg,
            float(np.trace(limit.crlb(rig, R_true, dict(est.windows)))),
        )


def error_summary(errs: list, traces: list, frames: int) -> dict:
    """RMS of rotation-vector errors ``errs`` (rad) against the RMS bound from the CRLB traces
    (rad^2), in degrees, with the efficiency RMS / bound and the frames used of ``frames``."""
    errs = np.array(errs).reshape(-1, 3)
    rms = math.degrees(math.sqrt(float((errs**2).sum(1).mean()))) if len(errs) else float("nan")
    bound = math.degrees(math.sqrt(float(np.mean(traces)))) if traces else float("nan")
    return {
        "frames": frames,
        "ok": len(errs),
        "rms_deg": rms,
        "bound_deg": bound,
        "efficiency": rms / bound,
        "mean_err_deg": math.degrees(float(np.linalg.norm(errs.mean(0)))) if len(errs) else float("nan"),
    }


def efficiency_case(
    rig: Rig,
    window: str = "quarter",
    inclination_deg: float = 20.0,
    frames: int = 30,
    solver: str = "lsq",
    line_fit: str = "centroid",
    refine: str = "none",
) -> dict:
    """Track a spin (:func:`spin_trajectory`) and compare with the bound, frame by frame.

    Returns ``frames``, ``ok`` (frames ok), ``rms_deg`` (tracker, ok frames), ``bound_deg``
    (sqrt of the mean trace of the per-frame CRLB, over the same frames and the windows read),
    ``efficiency`` (their ratio) and ``mean_err_deg`` (the mean error vector's length, deg: a
    part of the error that does not average out is bias).  ``line_fit``: the tracker's
    line-centre estimator (:data:`gridvision.encoder.linefit.LINE_FITS`); ``refine``: its last
    step (:data:`gridvision.encoder.refine.REFINE_MODES`).
    """
    errs, traces, n = [], [], 0
    for _status, e, _, tr in frames_against_bound(rig, window, inclination_deg, frames, solver, line_fit, refine):
        n += 1
        if e is not None:
            errs.append(e)
            traces.append(tr)
    return error_summary(errs, traces, n)


def photometric_case(rig: Rig, window: str = "quarter", inclination_deg: float = 20.0, frames: int = 10) -> dict:
    """Issue 20 part 2's second way, measured: the tracker (default estimator), then a
    photometric Gauss-Newton alignment of the windows it read against the exact renderer
    (:func:`gridvision.limit.ml_fit`, gain and offset known, not estimated), from the tracker's
    pose.  Returns :func:`efficiency_case`'s figures for the aligned poses plus ``tracker_rms_deg``
    and ``align_ms`` (mean seconds per frame set of the alignment, model set-up included, x 1000).
    The frames come from the same renderer the alignment models: a best case."""
    import time

    from ..core.conventions import rotvec_from_matrix
    from ..encoder.sequence import drive
    from ..encoder.tracking import RecoverConfig, Tracker
    from ..motion.trajectory import truth_velocity
    from ..render.frames import rendered

    traj = spin_trajectory(inclination_deg, frames)
    w0 = truth_velocity(traj.R_stator_from_rotor, traj.t_s)
    tracker = Tracker(rig, RecoverConfig(window=window), init_R=traj.R_stator_from_rotor[0], init_w_rad_s=w0)
    e_trk, e_al, traces, secs = [], [], [], []
    for step in drive(rendered(rig, traj), {"t": tracker}):
        est = step.estimates["t"]
        if est.status != "ok":
            continue
        R_true = traj.R_stator_from_rotor[step.frame.index]
        t0 = time.perf_counter()
        model = limit.ExpectedImage(rig, dict(est.windows))
        data = {n: img[est.windows[n].slices] for n, (img, _) in step.frame.images.items()}
        R = limit.ml_fit(model, data, est.R_stator_from_rotor)
        secs.append(time.perf_counter() - t0)
        e_trk.append(rotvec_from_matrix(est.R_stator_from_rotor @ R_true.T))
        e_al.append(rotvec_from_matrix(R @ R_true.T))
        traces.append(float(np.trace(limit.crlb(rig, R_true, dict(est.windows)))))
    out = error_summary(e_al, traces, len(traj))
    out["tracker_rms_deg"] = error_summary(e_trk, traces, len(traj))["rms_deg"]
    out["align_ms"] = 1e3 * float(np.mean(secs)) if secs else float("nan")
    return out


def rig_bound_deg(rig: Rig, window: str = "quarter", inclinations_deg=(0.0, 20.0, 40.0), spins_deg=(0.0, 2.5)) -> float:
    """A rig's physical limit in one figure (``sweep``'s ``bound`` objective): sqrt of the mean
    trace of the CRLB (:func:`gridvision.limit.crlb`, the rig's own noise and blur, ``window``
    quarter or full) over the poses :func:`gridvision.limit.inclined_pose` (inclination, spin)
    for the given values (inclinations above the rig's ``max_inclination_deg`` left out), deg.
    A noise-free rig's bound is the ADC's rounding floor (module docstring of limit)."""
    traces = [
        float(np.trace(limit.crlb(rig, limit.inclined_pose(i, s), window)))
        for i in inclinations_deg
        if i <= rig.max_inclination_deg
        for s in spins_deg
    ]
    if not traces:
        raise ValueError(
            f"rig {rig.name!r}: no pose within its max_inclination_deg "
            f"{rig.max_inclination_deg:g} among {inclinations_deg}"
        )
    return math.degrees(math.sqrt(float(np.mean(traces))))


def estimator_label(refine: str) -> str:
    """The limit suite's name of the estimator a case ran: the solver alone, or refined."""
    return "lines (default)" if refine == "none" else f"lines + {refine} refinement"


def limit_table(cases: list) -> list[str]:
    """Markdown rows of the ``limit`` suite: case, RMS, bound, efficiency."""
    lines = [
        "| case | estimator | ok / frames | RMS (deg) | bound (deg) | efficiency (RMS / bound) | wrong-ok |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        rms = c.errors.summary()["rms"][0]
        lines.append(
            f"| {c.case} | {estimator_label(c.extra.get('refine', 'none'))} | {c.counts['ok']} / {c.frames} | "
            f"{rms:.5f} | {c.extra['bound_deg']:.5f} | {c.extra['efficiency']:.2f} | {c.wrong_ok} |"
        )
    return lines


def limit_plot(cases: list, path):
    """RMS against the bound (log-log), one point per case, with the efficiency-1 and 1.5 lines;
    written to ``path`` (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.6, 4.2), dpi=110)
    for refine, filled in (("none", True), ("photometric", False)):
        for window, mk, col in (("quarter", "o", "C0"), ("full", "s", "C1")):
            cs = [c for c in cases if c.extra["window"] == window and c.extra.get("refine", "none") == refine]
            if cs:
                ax.scatter(
                    [c.extra["bound_deg"] for c in cs],
                    [c.errors.summary()["rms"][0] for c in cs],
                    marker=mk,
                    facecolors=col if filled else "none",
                    edgecolors=col,
                    label=f"{window} window, {estimator_label(refine)}",
                )
    b = np.array([c.extra["bound_deg"] for c in cases])
    b = b[np.isfinite(b)]
    if len(b):
        x = np.array([b.min() / 1.5, b.max() * 1.5])
        ax.plot(x, x, "k-", lw=0.8, label="RMS = bound")
        ax.plot(x, 1.5 * x, "k--", lw=0.8, label="efficiency 1.5 (issue 20 goal)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("Cramér-Rao bound, RMS (deg)")
    ax.set_ylabel("tracker RMS error (deg)")
    ax.set_title("Tracker against the physical limit")
    ax.legend(fontsize=7)
    fig.tight_layout()
    import os
    import tempfile
    from pathlib import Path

    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        Path(tmp).unlink(missing_ok=True)
    return path


#: the sweep of :func:`efficiency_sweep`: (read noise DN, full well e-, blur px) x windows x inclinations
SWEEP = {
    "noise": ((0.5, 0.0, 0.7), (2.0, 0.0, 0.7), (8.0, 0.0, 0.7), (2.0, 20000.0, 0.7), (2.0, 0.0, 0.0), (2.0, 0.0, 1.5)),
    "window": ("quarter", "full"),
    "inclination_deg": (0.0, 20.0, 40.0),
}


def efficiency_sweep(
    rig: Rig, frames: int = 30, quick: bool = False, progress=None, line_fit: str = "centroid", refine: str = "none"
) -> list[dict]:
    """:func:`efficiency_case` over :data:`SWEEP` (quick: 2 DN, blur 0.7 and sharp, one inclination,
    10 frames).  Rows carry the case's settings."""
    noise = SWEEP["noise"][1::3] if quick else SWEEP["noise"]
    incl = (20.0,) if quick else SWEEP["inclination_deg"]
    frames = 10 if quick else frames
    rows = []
    for read, fw, blur in noise:
        r = noisy_rig(rig, read, blur, fw)
        for window in SWEEP["window"]:
            for inc in incl:
                row = {
                    "read_noise_dn": read,
                    "full_well_e": fw,
                    "blur_px": blur,
                    "window": window,
                    "inclination_deg": inc,
                    **efficiency_case(r, window, inc, frames, line_fit=line_fit, refine=refine),
                }
                rows.append(row)
                if progress:
                    progress(row)
    return rows


def ml_spread(rig: Rig, R_stator_from_rotor: np.ndarray, n: int = 200, windows="quarter") -> dict:
    """The spread of direct maximum-likelihood fits (:func:`gridvision.limit.ml_fit`) of ``n``
    noisy renders of one pose against the bound: ``trace_ratio`` = trace(empirical MSE matrix
    about the truth) / trace(CRLB), its expected standard deviation ``trace_ratio_sd`` for
    Gaussian fits, ``rms_deg`` and ``bound_deg``."""
    from ..core.conventions import exp_so3, log_so3
    from ..render import RigRenderer

    fi = limit.fisher_information(rig, R_stator_from_rotor, windows)
    C = fi.crlb()
    model = limit.ExpectedImage(rig, fi.windows)
    r = RigRenderer(rig)
    start = exp_so3(np.array([3e-5, -2e-5, 4e-5])) @ R_stator_from_rotor
    errs = []
    for k in range(n):
        frames = r.render(R_stator_from_rotor, frame_index=k)
        data = {s: frames[s][w.slices] for s, w in fi.windows.items()}
        errs.append(log_so3(limit.ml_fit(model, data, start) @ R_stator_from_rotor.T))
    errs = np.array(errs)
    emp = errs.T @ errs / n
    return {
        "n": n,
        "trace_ratio": float(np.trace(emp) / np.trace(C)),
        "trace_ratio_sd": float(np.sqrt(2 * np.trace(C @ C) / n) / np.trace(C)),
        "rms_deg": limit.rms_deg(emp),
        "bound_deg": limit.rms_deg(C),
    }


def line_bias_curve(
    rig: Rig,
    steps: int = 40,
    bins: int = 20,
    axis_min: float = 0.97,
    line_fit: str = "centroid",
    blur_model: str = "discrete",
) -> dict:
    """Line-centre error of :func:`gridvision.encoder.extract.measure_lines` against the line's true
    sub-pixel phase, noiseless frames of ``rig`` (its blur applied, its noise switched off).

    The rotor is moved from :func:`gridvision.limit.inclined_pose` (20 deg, spin 3.7 deg) by
    ``steps`` rotations about a generic stator axis covering 2.2 px of image motion, so every
    line crosses at least two pixels.  Sites whose normal is within acos(``axis_min``) of a pixel
    axis are kept; the phase is the true centre's coordinate along that axis minus its nearest
    integer (pixel centres are integers: phase 0 is a line centred on a pixel), in [-0.5, 0.5);
    the error is signed along that axis (px).

    ``line_fit``: ``centroid`` (extract's estimator) or ``profile``
    (:func:`gridvision.encoder.linefit.refine_lines` on extract's points).

    Returns ``phase`` (bin centres), ``mean_px``, ``std_px``, ``count`` per bin, and
    ``rms_bias_px`` / ``peak_bias_px`` of the binned means.
    """
    from ..core.conventions import exp_so3
    from ..encoder import extract
    from ..encoder.judge import Thresholds
    from ..render import RigRenderer
    from ..rig.optics import line_width_px
    from ..rig.window import Window

    rig = dataclasses.replace(rig, noise=NoiseSpec())
    th = Thresholds()
    R0 = limit.inclined_pose(20.0, 3.7)
    axis = np.array([0.3, 0.8, -0.52])
    axis /= np.linalg.norm(axis)
    px_per_rad = rig.cameras[0].fx_px * rig.radius_mm / rig.sensors[0].working_distance_mm
    ts = np.linspace(0.0, 2.2 / px_per_rad, steps)
    r = RigRenderer(rig)
    phase, err = [], []
    for t in ts:
        R = exp_so3(axis * t) @ R0
        frames = r.render(R)
        for cam in rig.cameras:
            full = Window.full(cam.width_px, cam.height_px)
            lp = extract.measure_lines(
                frames[cam.name],
                full,
                cam,
                R,
                rig.grid,
                rig.radius_mm,
                th.narrow_search_px,
                line_width_px(rig, cam),
                th.min_contrast,
                th.faint_fraction,
                bit_depth=cam.spec.bit_depth,
            )
            if line_fit == "profile":
                from ..encoder.linefit import refine_lines

                lp = refine_lines(
                    frames[cam.name],
                    full,
                    lp,
                    cam,
                    rig.radius_mm,
                    line_width_px(rig, cam),
                    rig.blur.defocus_sigma_px,
                    bit_depth=cam.spec.bit_depth,
                    blur_model=blur_model,
                )
            n = lp.normal_px
            dom = np.argmax(np.abs(n), axis=1)
            nd = n[np.arange(len(n)), dom]
            keep = np.abs(nd) >= axis_min
            true_uv = lp.uv_px - lp.offset_px[:, None] * n
            c = true_uv[np.arange(len(n)), dom]
            phase.append((c - np.round(c))[keep])
            err.append((lp.offset_px * np.sign(nd))[keep])
    phase, err = np.concatenate(phase), np.concatenate(err)
    edges = np.linspace(-0.5, 0.5, bins + 1)
    idx = np.clip(np.digitize(phase, edges) - 1, 0, bins - 1)
    count = np.bincount(idx, minlength=bins)
    mean = np.bincount(idx, err, bins) / np.maximum(count, 1)
    std = np.sqrt(np.maximum(np.bincount(idx, err**2, bins) / np.maximum(count, 1) - mean**2, 0.0))
    good = count > 0
    return {
        "phase": 0.5 * (edges[1:] + edges[:-1]),
        "mean_px": np.where(good, mean, np.nan),
        "std_px": np.where(good, std, np.nan),
        "count": count,
        "rms_bias_px": float(np.sqrt(np.mean(mean[good] ** 2))),
        "peak_bias_px": float(np.abs(mean[good]).max()),
        "sites": int(len(err)),
        "rms_err_px": float(np.sqrt(np.mean(err**2))),
    }
