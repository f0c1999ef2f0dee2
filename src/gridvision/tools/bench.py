"""Accuracy and speed benchmark of a sensor design (library API of ``gridvision bench``).

Every case streams frames: render (exact backend) -> recover (:class:`Tracker`) -> compare with
the truth that rendered them -> fold into running statistics.  No dataset is held in memory:
errors go into fixed-size accumulators (running max and sum of squares, and a fixed
logarithmic histogram for percentiles), so memory does not grow with the number of frames; only
the cases plotted over time keep their (short) series.

Suites:

* ``table2``  the paper's Table 2 motion list, tracked; side by side with the paper's table
* ``random``  random orientations over the shaft cone with full spin, each acquired with no
  start (plain grid: error modulo the spin symmetry; and a grey-coded grid)
* ``noise``   read noise and defocus sweep
* ``spacing`` grid spacing vs speed at the quarter window's readout rate: where tracking
  starts to lose lock
* ``window``  quarter window vs full frame
* ``sensors`` one sensor vs two
* ``solver``  the patent's closed forms (no least-squares step) vs least squares, on the same frames
* ``fusion``  drift over a long wandering motion: the paper's incremental encoder alone (its own
  integration, and on SO(3)), and fused with the grid encoder by a complementary filter
* ``integrity`` the hostile-input corpus (:mod:`gridvision.tools.hostile`, all but its file classes)
  run in memory: per class, availability (share of frames ``ok``) and integrity (wrong-ok
  count, the largest error / protection level ratio, ``ok`` frames above 0.5 deg)
* ``motor``   the spherical motor's closed loop (:mod:`gridvision.motor.sim`) on a Table 2 motion:
  tracking error with true-state feedback against the encoder in the loop (and a perfect
  sensor with the encoder's timing), against frame rate and readout window size
* ``limit``   the tracker's RMS error against the Cramér-Rao bound (:mod:`gridvision.limit`) over
  noise, blur, window and shaft inclination: the efficiency RMS / bound (:mod:`gridvision.tools.limitbench`)

Every suite counts **wrong-ok** frames: ``ok`` frames whose error exceeds their own
``protection_deg`` (an ``ok`` frame without a finite protection level makes no promise and
counts too), and the largest error / protection ratio.
"""

from __future__ import annotations

import contextvars
import dataclasses
import itertools
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..core import conventions as cv
from ..encoder.identify import spin_symmetry_deg
from ..motion.evaluate import ERROR_BIN_EDGES_DEG, rotation_errors_deg
from ..motion.trajectory import Trajectory, constant_rate, random_cone, table2, table2_rows
from ..rig.readout import frame_rate_hz
from ..rig.spec import CodingSpec, Rig, with_sensor_noise
from ..rig.window import Window
from .report import case_table, integrity_table, write_report  # noqa: F401  (the bench's report)

__all__ = [
    "SUITES",
    "ErrorAccumulator",
    "CaseResult",
    "run_case",
    "run_cases",
    "run_bench",
    "write_report",
    "integrity_cases",
    "motor_cases",
    "WRONG_OK_DEG",
]

SUITES = (
    "table2",
    "random",
    "noise",
    "spacing",
    "window",
    "sensors",
    "solver",
    "fusion",
    "integrity",
    "motor",
    "limit",
)

#: an ok frame farther than this from the truth is "a wrong answer that looks right" whatever
#: its protection level says (the ok_above_0.5deg count)
WRONG_OK_DEG = 0.5

#: whether the cases draw transient progress bars (frames, or cases of a suite) on stderr: set
#: for the duration of :func:`run_bench` by its ``case_progress``
_CASE_BARS: contextvars.ContextVar[bool] = contextvars.ContextVar("gridvision_bench_case_bars", default=False)


def _bar_iter(items, desc: str, total: int | None = None, unit: str = "frame"):
    """``items`` as they are, or wrapped in a transient tqdm bar when case bars are on (drawn on a
    terminal only)."""
    if not _CASE_BARS.get():
        return items
    from tqdm import tqdm

    return tqdm(
        items, desc=desc, total=total, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True, disable=None
    )


class ErrorAccumulator:
    """Streaming max, RMS and percentiles of per-frame errors (n, 4) [total, X, Y, Z] deg."""

    def __init__(self):
        self.n = 0
        self.max = np.zeros(4)
        self.sumsq = np.zeros(4)
        self.hist = np.zeros((4, len(ERROR_BIN_EDGES_DEG) - 1), np.int64)

    def add(self, err: np.ndarray) -> None:
        """Fold in errors ``(n, 4)`` or ``(4,)`` deg [total, X, Y, Z]; rows with a NaN total are skipped."""
        e = np.atleast_2d(err)
        e = e[np.isfinite(e[:, 0])]
        if len(e) == 0:
            return
        self.n += len(e)
        self.max = np.maximum(self.max, e.max(axis=0))
        self.sumsq += (e**2).sum(axis=0)
        for c in range(4):
            self.hist[c] += np.histogram(np.clip(e[:, c], 0, 359.0), ERROR_BIN_EDGES_DEG)[0]

    def percentile(self, q: float) -> np.ndarray:
        """Upper bin edge at which the cumulative count reaches q % (conservative)."""
        out = np.full(4, np.nan)
        if self.n == 0:
            return out
        for c in range(4):
            cum = np.cumsum(self.hist[c])
            i = int(np.searchsorted(cum, q / 100.0 * self.n))
            out[c] = ERROR_BIN_EDGES_DEG[min(i + 1, len(ERROR_BIN_EDGES_DEG) - 1)]
        return out

    def summary(self) -> dict:
        """``{n, max, rms, p99}``, each a list [total, X, Y, Z] in deg (NaN when empty)."""
        if self.n == 0:
            nan = [float("nan")] * 4
            return {"n": 0, "max": nan, "rms": nan, "p99": nan}
        return {
            "n": self.n,
            "max": self.max.tolist(),
            "rms": np.sqrt(self.sumsq / self.n).tolist(),
            "p99": self.percentile(99.0).tolist(),
        }


@dataclass
class CaseResult:
    """One bench case: frames and counts per status, streaming error statistics (deg), the
    integrity figures (``wrong_ok``: ok frames farther from the truth than their protection
    level; ``max_error_over_protection``; ``ok_above_half_deg``), seconds spent rendering and
    recovering, the readout model's frame rate (Hz) and optional per-frame series.
    """

    suite: str
    case: str
    frames: int = 0
    counts: dict = field(default_factory=lambda: {"ok": 0, "ambiguous": 0, "lost": 0, "bad-image": 0})
    errors: ErrorAccumulator = field(default_factory=ErrorAccumulator)
    ok_above_half_deg: int = 0
    wrong_ok: int | None = 0  # ok frames with error > protection_deg (None: no protection concept)
    max_error_over_protection: float = 0.0
    ok_without_protection: int = 0
    render_s: float = 0.0
    recover_s: float = 0.0
    readout_fps: float = float("nan")
    series: dict | None = None  # kept only when asked for (plots over time)
    extra: dict = field(default_factory=dict)
    has_status: bool = True  # False: the path gives poses without a status (fusion's filters)

    def as_dict(self) -> dict:
        """The case as a JSON-ready dict (``results.json``; NaN where a figure does not apply)."""
        s = self.errors.summary()
        return {
            "suite": self.suite,
            "case": self.case,
            "frames": self.frames,
            **self.counts,
            "error_frames": s["n"],
            "max_deg": s["max"],
            "rms_deg": s["rms"],
            "p99_deg": s["p99"],
            "ok_above_0.5deg": self.ok_above_half_deg,
            "wrong_ok": self.wrong_ok,
            "max_error_over_protection": self.max_error_over_protection if self.wrong_ok is not None else float("nan"),
            "ok_without_protection": self.ok_without_protection,
            "render_fps": self.frames / self.render_s if self.render_s > 0 else float("nan"),
            "recover_fps": self.frames / self.recover_s if self.recover_s > 0 else float("nan"),
            "readout_fps": self.readout_fps,
            "has_status": self.has_status,
            **self.extra,
            **({} if self.has_status else {k: None for k in self.counts}),
        }

    def record(self, status: str, err=None, protection_deg: float = float("nan"), add_error: bool = True) -> None:
        """Count one frame: its status; its errors ``[total, X, Y, Z]`` deg (None or NaN: no
        pose) into the accumulator; and, for an ``ok`` frame, whether it keeps its promise:
        wrong-ok when ``err[0]`` is not within ``protection_deg`` (a NaN protection level is no
        promise and counts), the error / protection ratio, and ``ok_above_0.5deg``."""
        self.frames += 1
        self.counts[status] = self.counts.get(status, 0) + 1
        e = np.full(4, np.nan) if err is None else np.asarray(err, float).reshape(4)
        if add_error and np.isfinite(e[0]):
            self.errors.add(e)
        if status != "ok":
            return
        p = float(protection_deg)
        if not np.isfinite(p):
            self.ok_without_protection += 1
        if self.wrong_ok is not None and not (e[0] <= p):
            self.wrong_ok += 1
        if np.isfinite(p) and p > 0 and np.isfinite(e[0]):
            ratio = e[0] / p
        else:
            ratio = 0.0 if e[0] == 0 and p == 0 else float("inf")
        self.max_error_over_protection = max(self.max_error_over_protection, ratio)
        if not (e[0] <= WRONG_OK_DEG):
            self.ok_above_half_deg += 1


def run_case(
    suite: str,
    case: str,
    rig: Rig,
    traj: Trajectory,
    *,
    window: str = "quarter",
    solver: str = "lsq",
    init: str = "truth",
    keep_series: bool = False,
) -> CaseResult:
    """Stream one trajectory through render -> recover -> compare (:func:`run_cases` with one
    recovery configuration)."""
    from ..encoder.tracking import RecoverConfig

    return run_cases(
        suite, {case: RecoverConfig(window=window, solver=solver)}, rig, traj, init=init, keep_series=keep_series
    )[0]


def run_cases(
    suite: str, configs: dict, rig: Rig, traj: Trajectory, *, init: str = "truth", keep_series: bool = False
) -> list[CaseResult]:
    """Stream one trajectory through render -> recover -> compare, with one tracker per
    recovery configuration (``configs``: case name -> RecoverConfig) on the same frames.

    ``init``: ``truth`` tracks from the first frame's truth (pose and angular velocity);
    ``each`` acquires every frame with no start (independent orientations); errors of
    ``ambiguous`` estimates are taken modulo the grid's spin symmetry.  With two or more
    configurations each case's ``extra["max_deg_from_first"]`` is the largest angle between its
    estimate and the first configuration's where both are ``ok``.
    """
    from ..encoder.sequence import drive
    from ..encoder.tracking import Tracker
    from ..motion.trajectory import truth_velocity
    from ..render.frames import rendered

    names = list(configs)
    results = {n: CaseResult(suite, n) for n in names}
    w0 = truth_velocity(traj.R_stator_from_rotor, traj.t_s)

    def new_tracker(name, start: bool = False):
        return Tracker(
            rig,
            configs[name],
            init_R=traj.R_stator_from_rotor[0] if start else None,
            init_w_rad_s=w0 if start else None,
        )

    trackers = {n: new_tracker(n, init == "truth") for n in names}
    sym = spin_symmetry_deg(rig.grid)
    series = {n: {"t_s": [], "R": [], "status": [], "err": []} for n in names} if keep_series else None
    win_used = {n: None for n in names}
    apart = {n: 0.0 for n in names}
    for step in _bar_iter(
        drive(rendered(rig, traj), trackers, fresh=new_tracker if init == "each" else None),
        f"{suite}: {', '.join(names)}",
        len(traj),
    ):
        i = step.frame.index
        R_true = traj.R_stator_from_rotor[i]
        first = step.estimates[names[0]]
        for n in names:
            res, est = results[n], step.estimates[n]
            res.recover_s += step.seconds[n]
            res.render_s += step.frame.render_s
            if est.windows and win_used[n] is None:
                win_used[n] = next(iter(est.windows.values()))
            R = est.R_stator_from_rotor
            if n != names[0] and est.status == "ok" and first.status == "ok":
                apart[n] = max(apart[n], float(np.rad2deg(cv.angle_between_rotations(R, first.R_stator_from_rotor))))
            err = np.full(4, np.nan)
            # error statistics cover the frames a user may use: ok ones, and ambiguous ones whose
            # only ambiguity is the grid's spin symmetry (their error taken modulo it); ok frames
            # are judged against their own protection level (wrong-ok)
            spin_only = est.status == "ambiguous" and sym < 360 and "plain grid acquired without a start" in est.reason
            if R is not None and (est.status == "ok" or spin_only):
                err = rotation_errors_deg(R[None], R_true[None], sym if spin_only else 0.0)[0]
            res.record(est.status, err, est.protection_deg)
            if series is not None:
                sr = series[n]
                sr["t_s"].append(step.frame.t_s)
                sr["R"].append(R if R is not None else np.full((3, 3), np.nan))
                sr["status"].append(est.status)
                sr["err"].append(err)
    out = []
    for n in names:
        res = results[n]
        if win_used[n] is not None:
            res.readout_fps = frame_rate_hz(rig.sensors[0], win_used[n])
        if series is not None:
            res.series = {k: np.array(v) for k, v in series[n].items()}
        if len(names) > 1 and n != names[0]:
            res.extra["max_deg_from_first"] = apart[n]
        out.append(res)
    return out


# --------------------------------------------------------------------------- suites


def _table2_side_by_side(res: CaseResult, traj: Trajectory) -> list[dict]:
    """Per Table 2 row: specified, the paper's measured, and gridvision's recovered
    (phi_X, phi_Y, phi_z), the latter the mean over the frames held at that step."""
    rows = table2_rows()
    labels = np.array(traj.label)
    ang = np.full((len(traj), 3), np.nan)
    Rs = res.series["R"]
    have = np.isfinite(Rs).all(axis=(1, 2))
    if have.any():
        ang[have] = np.rad2deg(cv.paper_angles_from_matrix(Rs[have])[:, :3])
    out = []
    from ..incremental.paperstudy import printed_max_errors

    printed = printed_max_errors()
    for r in rows:
        sel = labels == f"{r['group']},{r['step']}"
        rec = np.nanmean(ang[sel], axis=0) if sel.any() and np.isfinite(ang[sel]).any() else np.full(3, np.nan)
        spec = np.array([r["spec_phi_x_deg"], r["spec_phi_y_deg"], r["spec_phi_z_deg"]])
        meas = np.array([r["meas_phi_x_deg"], r["meas_phi_y_deg"], r["meas_phi_z_deg"]])
        out.append(
            {
                "group": r["group"],
                "step": r["step"],
                "spec": spec.tolist(),
                "paper": meas.tolist(),
                "paper_max_err": float(np.max(np.abs(meas - spec))),
                "paper_printed_max_err": printed.get((r["group"], r["step"])),
                "gridvision": rec.tolist(),
                "gridvision_max_err": float(np.max(np.abs(rec - spec))) if np.isfinite(rec).all() else float("nan"),
                "frames": int(sel.sum()),
            }
        )
    return out


NOISE_PRESETS = ("as-given", "realistic")


def rig_as_run(rig: Rig, noise_preset: str = "as-given") -> Rig:
    """The rig the suites run: ``as-given`` (the rig's own [noise] and [blur]), or ``realistic``
    (:func:`gridvision.rig.with_sensor_noise`: 2 DN read noise, 0.7 px defocus, replacing the
    rig's)."""
    if noise_preset not in NOISE_PRESETS:
        raise ValueError(f"noise preset {noise_preset!r}: choose one of {', '.join(NOISE_PRESETS)}")
    return with_sensor_noise(rig) if noise_preset == "realistic" else rig


def run_bench(
    rig: Rig,
    suites=SUITES,
    quick: bool = False,
    progress=None,
    case_progress: bool = False,
    noise_preset: str = "as-given",
) -> dict:
    """Run the suites on ``rig_as_run(rig, noise_preset)``; returns {"cases": [CaseResult...],
    "table2": rows, "plots_data": ..., "rig_as_run": the rig}.

    ``progress``: called with each suite's name as it starts; ``case_progress``: every case draws
    a transient progress bar (its frames, or the suite's cases) on stderr.  The noise suite
    sweeps noise and blur itself, on the rig's other settings."""
    rig = rig_as_run(rig, noise_preset)
    token = _CASE_BARS.set(bool(case_progress))
    try:
        return _run_suites(rig, suites, quick, progress)
    finally:
        _CASE_BARS.reset(token)


def _run_suites(rig: Rig, suites, quick: bool, progress) -> dict:
    """The body of :func:`run_bench`."""
    say = progress or (lambda msg: None)
    cases: list[CaseResult] = []
    extra: dict = {}
    base_noisy = rig  # as run: noise_preset applied by run_bench
    if "table2" in suites:
        say("table2")
        r, extra["table2"], extra["table2_series"] = _table2_suite(base_noisy, quick)
        cases.append(r)
    if "random" in suites:
        say("random")
        cases.extend(_random_suite(base_noisy, quick))
    motion = table2(("XYz",), frame_rate_hz=30.0, dwell_s=0.1 if quick else 0.5, transition_s=0.6 if quick else 1.0)
    if "noise" in suites:
        say("noise")
        cases.extend(_noise_suite(rig, motion, quick))
    if "spacing" in suites:
        say("spacing")
        cases.extend(_spacing_suite(base_noisy, quick))
    if "window" in suites:
        say("window")
        for w in ("quarter", "full"):
            cases.append(run_case("window", w, base_noisy, motion, window=w))
    if "sensors" in suites:
        say("sensors")
        one = dataclasses.replace(base_noisy, sensors=base_noisy.sensors[:1])
        cases.append(run_case("sensors", "single (first sensor)", one, motion))
        if len(rig.sensors) > 1:
            cases.append(run_case("sensors", f"all {len(rig.sensors)}", base_noisy, motion))
    if "solver" in suites:
        say("solver")
        cases.extend(_solver_suite(base_noisy, motion))
    if "fusion" in suites:
        say("fusion")
        cases.extend(fusion_cases(rig, 8.0 if quick else 60.0))
    if "integrity" in suites:
        say("integrity")
        cases.extend(integrity_cases(quick, rig=rig))
    if "motor" in suites:
        say("motor")
        cases.extend(motor_cases(rig, quick))
    if "limit" in suites:
        say("limit")

        cases.extend(limit_cases(rig, quick))
    return {"cases": cases, "rig_as_run": rig, **extra}


def _table2_suite(rig: Rig, quick: bool) -> tuple[CaseResult, list, dict]:
    """The paper's Table 2 motions: the case, its side-by-side rows and its series (the case keeps none)."""
    traj = (
        table2(("X", "XYz"), frame_rate_hz=30.0, dwell_s=0.2, transition_s=0.6) if quick else table2(frame_rate_hz=30.0)
    )
    r = run_case("table2", "paper motions, noisy", rig, traj, keep_series=True)
    side_by_side = _table2_side_by_side(r, traj)
    series = {
        "t_s": r.series["t_s"],
        "R": r.series["R"],
        "err": r.series["err"],
        "R_true": traj.R_stator_from_rotor,
        "label": list(traj.label),
    }
    r.series = None
    return r, side_by_side, series


def _random_suite(rig: Rig, quick: bool) -> list[CaseResult]:
    """Random orientations in the cone, each acquired on its own, on a plain and a grey-coded grid."""
    n = 12 if quick else 300
    traj = random_cone(n, rig.max_inclination_deg, seed=5)
    cases = []
    plain = dataclasses.replace(rig, grid=dataclasses.replace(rig.grid, coding=CodingSpec(kind="none")))
    cases.append(
        run_case(
            "random",
            f"cone {rig.max_inclination_deg:g} deg, plain, acquired",
            plain,
            traj,
            init="each",
            window="full",
        )
    )
    grey = dataclasses.replace(rig, grid=dataclasses.replace(rig.grid, coding=CodingSpec(kind="grey")))
    cases.append(
        run_case(
            "random",
            f"cone {rig.max_inclination_deg:g} deg, grey-coded, acquired",
            grey,
            traj,
            init="each",
            window="full",
        )
    )
    return cases


def _noise_suite(rig: Rig, motion, quick: bool) -> list[CaseResult]:
    """``motion`` tracked on ``rig`` with sensor noise and defocus blur set case by case."""
    cases = []
    sigmas = (0.0, 2.0, 8.0) if quick else (0.0, 1.0, 2.0, 4.0, 8.0, 16.0)
    blurs = (0.7,) if quick else (0.0, 0.7, 1.5)
    for b in blurs:
        for sg in sigmas:
            r = run_case("noise", f"sigma {sg:g} DN, blur {b:g} px", with_sensor_noise(rig, sg, b), motion)
            r.extra.update(noise_dn=sg, blur_px=b)
            cases.append(r)
    return cases


def _spacing_suite(rig: Rig, quick: bool) -> list[CaseResult]:
    """Spins at rising speeds on grids of several spacings, full frames at their readout rate."""
    # full frames at the full frame's readout rate, so that coarse grids still show several
    # cells: speed against the grid spacing, the patent's trade-off
    cam0 = rig.sensors[0]
    f_fps = frame_rate_hz(cam0, Window.full(cam0.width_px, cam0.height_px))
    spacings = (2.5, 5.0, 10.0)
    speeds = (360.0, 1440.0, 5760.0) if quick else (180.0, 360.0, 720.0, 1440.0, 2880.0, 5760.0, 11520.0)
    ramp, dur = (0.05, 0.1) if quick else (0.1, 0.25)
    from ..encoder.tracking import search_radius_px

    cases = []
    for d in spacings:
        g = dataclasses.replace(rig.grid, d_alpha_deg=d, d_beta_deg=d)
        for v in speeds:
            # rated for the case's speed and for its ramp's peak acceleration (cosine ramp:
            # pi/2 v / ramp), so that the suite measures lock against speed within the ratings
            rig_v = dataclasses.replace(rig, grid=g, rated_speed_deg_s=v, rated_accel_deg_s2=np.pi / 2 * v / ramp)
            # spin about the (tilted) shaft, so it stays in its feasible cone as a real
            # joint's does, plus the ramp up from rest
            R0 = random_cone(1, 20.0, seed=2).R_stator_from_rotor[0]
            traj = constant_rate(tuple(R0[:, 0]), v, dur, f_fps, ramp_s=ramp, start=R0)
            r = run_case("spacing", f"d {d:g} deg, {v:g} deg/s", rig_v, traj, window="full")
            r_m, within = search_radius_px(rig_v, rig_v.cameras[0], 1.0 / f_fps)
            r.extra.update(spacing_deg=d, speed_deg_s=v, search_px=r_m, within_limit=within)
            cases.append(r)
    return cases


def _solver_suite(rig: Rig, motion) -> list[CaseResult]:
    """The two solvers on the same frames of ``motion`` (one render, two trackers)."""
    from ..encoder.tracking import RecoverConfig

    return run_cases(
        "solver",
        {
            "lsq (full frame)": RecoverConfig(window="full"),
            "patent closed forms (full frame)": RecoverConfig(window="full", solver="patent"),
        },
        rig,
        motion,
    )


def motor_cases(
    rig: Rig, quick: bool = True, duration_s: float | None = None, motor: str | None = None
) -> list[CaseResult]:
    """The motor's closed loop (:func:`gridvision.motor.sim.simulate`) on the ``table2-short``
    motion (the paper's XYz group, 0.6 s moves) with the first motor preset and the patent's
    allocation, the rig noisy (2 DN, 0.7 px): true-state feedback; a perfect sensor with the
    encoder's timing (``delayed``) and the encoder itself against the frame rate (quarter
    window; the readout's 482 fps and slower), with the controller's rotor model exact and with
    its inertia 20 % off (so that predicting over the latency is not exact); the encoder against
    the window size (each at its readout rate); the encoder without latency compensation
    (``hold``); truth and encoder with the ``newton`` allocation (smooth currents).  The quick
    size runs 0.6 s of the motion at two frame rates and two windows, the full size the whole
    2.6 s at four and four.  Per case ``extra`` holds the tracking
    error (deg), the frame rate and latency, the allocation energy and the clamp share; the
    encoder's frames are counted and judged as in the other suites.
    """
    from ..motor import sim as ms
    from ..motor.model import MOTOR_PRESETS, load_motor
    from ..rig.readout import quarter_window

    m = load_motor(motor or MOTOR_PRESETS[0])
    plant = ms.RotorPlant.from_motor(m)
    ref = ms.load_reference("table2-short")
    T = duration_s if duration_s is not None else (0.6 if quick else None)
    noisy = rig
    s0 = noisy.sensors[0]
    q = quarter_window(s0)
    qfps = ms.encoder_frame_rate_hz(noisy, q)

    def centred(frac: float) -> str:
        h, w = int(s0.height_px * frac), int(s0.width_px * frac)
        r0, c0 = (s0.height_px - h) // 2, (s0.width_px - w) // 2
        return f"{r0}-{r0 + h - 1}:{c0}-{c0 + w - 1}"

    rates = (120.0, qfps) if quick else (60.0, 120.0, 240.0, qfps)
    fracs = (1.0,) if quick else (0.35, 0.75, 1.0)
    runs = [
        ("truth", "-", dict(feedback="truth")),
        ("truth, model inertia +20 %", "-", dict(feedback="truth", model_inertia_error=0.2)),
    ]
    for err, tag in ((0.0, ""), (0.2, ", model inertia +20 %")):
        for f in rates:
            rate = dict(frame_rate_hz=f) if f != qfps else {}
            runs += [
                (f"{fb}, quarter, {f:.0f} fps{tag}", "quarter", dict(feedback=fb, model_inertia_error=err, **rate))
                for fb in ("delayed", "encoder")
            ]
    for fr in fracs:
        label = "full" if fr == 1.0 else f"{fr:g} x {fr:g}"
        runs.append((f"encoder, window {label}", label, dict(feedback="encoder", window=centred(fr))))
    runs.append(
        (
            f"encoder, quarter, {qfps:.0f} fps, hold (no prediction)",
            "quarter",
            dict(feedback="encoder", prediction="hold"),
        )
    )
    runs += [
        ("truth, newton allocation", "-", dict(feedback="truth", allocation="newton")),
        (
            f"encoder, quarter, {qfps:.0f} fps, newton allocation",
            "quarter",
            dict(feedback="encoder", allocation="newton"),
        ),
    ]
    out = []
    for name, wlabel, kw in _bar_iter(runs, "motor: closed-loop runs", len(runs), unit="run"):
        cfg = ms.SimConfig(**kw)
        r = ms.simulate(plant, ms.motor_actuator(m, cfg.allocation), ref, noisy, cfg, duration_s=T)
        s = r.summary()
        res = CaseResult("motor", name, wrong_ok=None if cfg.feedback != "encoder" else 0)
        if cfg.feedback == "encoder":
            err = rotation_errors_deg(r.frame_R, r.frame_R_true)
            for k in range(len(r.frame_status)):
                res.record(
                    str(r.frame_status[k]), err[k] if r.frame_status[k] == "ok" else None, r.frame_protection_deg[k]
                )
        res.readout_fps = r.frame_rate_hz
        res.extra.update(
            {
                "feedback": cfg.feedback,
                "prediction": cfg.prediction,
                "allocation": cfg.allocation,
                "window": r.window or "-",
                "window_label": wlabel,
                "frame_rate_hz": r.frame_rate_hz,
                "latency_ms": 1e3 * r.latency_s,
                "model_inertia_error": cfg.model_inertia_error,
                "motion": ref.name,
                "duration_s": s["duration_s"],
                "motor": m.name,
                "tracking_rms_deg": s["tracking_error_rms_deg"],
                "tracking_max_deg": s["tracking_error_max_deg"],
                "energy_A2_s": s["energy_integral_A2_s"],
                "clamped_fraction": s["clamped_fraction"],
                "allocation_fallbacks": s["allocation_fallbacks"],
                "current_step_rms_A": s["current_step_rms_A"],
                "loop_seconds": r.seconds,
                "coast_ticks": s["coast_ticks"],
            }
        )
        out.append(res)
    return out


def integrity_cases(quick: bool = True, classes=None, rig: Rig | None = None) -> list[CaseResult]:
    """The hostile-input corpus (:func:`gridvision.tools.hostile.corpus`, without its file classes:
    those need files and run through the CLI in ``tests/tools/test_hostile.py``), each case recovered
    in memory (:func:`gridvision.tools.hostile.run_in_memory`); one :class:`CaseResult` per class.

    The corpus brings its own rigs (the README's grey-coded rig, patent-dual variants); ``extra``
    holds the class's availability (share of frames ok), how many of its cases break their own
    expectations (frames that must not be ok, re-acquisition ...) and, under ``per_case``, each
    case's counts, wrong-ok and violations.  ``rig``: the rig the patent-dual cases are built
    on (:func:`gridvision.tools.hostile.corpus`; None: patent-dual).
    """
    from . import hostile

    out: dict[str, CaseResult] = {}
    for case in _bar_iter(
        hostile.corpus(quick=quick, classes=classes, include_files=False, rig=rig),
        "integrity: hostile cases",
        unit="case",
    ):
        _ = case.frames  # rendered (and cached across cases) before the timed recovery
        run = hostile.run_in_memory(case)
        res = out.setdefault(
            case.cls,
            CaseResult(
                "integrity",
                case.cls,
                extra={"cases": 0, "cases_failing_expectations": 0, "wrong_ambiguous": 0, "per_case": []},
            ),
        )
        res.recover_s += run.seconds
        one = CaseResult("integrity", case.name)
        for o in run.outcomes:
            e = o.err4 if np.isfinite(o.err4[0]) else None
            res.record(o.status, e, o.protection_deg)
            one.record(o.status, e, o.protection_deg)
        viol = run.violations
        # issue 19: an ambiguous frame farther from the truth, modulo the set it names, than its protection
        wrong_amb = sum(o.wrong_ambiguous for o in run.outcomes)
        res.extra["wrong_ambiguous"] += wrong_amb
        res.extra["cases"] += 1
        res.extra["cases_failing_expectations"] += bool(viol)
        res.extra["per_case"].append(
            {
                "case": case.name,
                "frames": one.frames,
                **one.counts,
                "wrong_ok": one.wrong_ok,
                "wrong_ambiguous": wrong_amb,
                "promise": case.expect.promise,
                "max_error_over_protection": one.max_error_over_protection,
                "ok_above_0.5deg": one.ok_above_half_deg,
                "max_ok_error_deg": max([o.error_deg for o in run.outcomes if o.status == "ok"], default=float("nan")),
                "expect": case.expect.describe(),
                "violations": viol,
                "note": case.note,
                "statuses": "".join(
                    {"ok": "o", "ambiguous": "a", "lost": "L", "bad-image": "B"}.get(o.status, "?")
                    for o in run.outcomes
                ),
            }
        )
    for res in out.values():
        res.extra["availability"] = res.counts["ok"] / max(res.frames, 1)
    hostile.clear_caches()
    return list(out.values())


def limit_cases(rig: Rig, quick: bool = False, frames: int = 30) -> list:
    """``bench --suite limit``: :func:`efficiency_sweep`'s cases on ``rig`` (its noise and blur
    replaced by each case's), as :class:`gridvision.tools.bench.CaseResult` rows whose ``extra``
    holds the case's settings, ``bound_deg`` and ``efficiency``.  Inclinations above the rig's
    ``max_inclination_deg`` are left out.  Every case runs twice: the tracker's default estimator
    and with ``refine="photometric"`` (:mod:`gridvision.encoder.refine`), ``extra["refine"]``."""
    from .limitbench import SWEEP, error_summary, frames_against_bound, noisy_rig

    noise = SWEEP["noise"][1::4] if quick else SWEEP["noise"]
    incl = (
        (min(20.0, rig.max_inclination_deg),)
        if quick
        else tuple(i for i in SWEEP["inclination_deg"] if i <= rig.max_inclination_deg)
    )
    frames = 10 if quick else frames
    out = []
    for read, fw, blur in noise:
        r = noisy_rig(rig, read, blur, fw, seed=rig.noise.seed or 1)
        for window, inc, refine in itertools.product(SWEEP["window"], incl, ("none", "photometric")):
            shot = f", {fw:g} e- full well" if fw else ""
            res = CaseResult("limit", f"{read:g} DN{shot}, blur {blur:g} px, {window}, shaft {inc:g} deg")
            errs, traces = [], []
            for status, e, prot, tr in frames_against_bound(r, window, inc, frames, refine=refine):
                err4 = None if e is None else np.degrees(np.concatenate([[np.linalg.norm(e)], np.abs(e)]))
                res.record(status, err4, prot)
                if e is not None:
                    errs.append(e)
                    traces.append(tr)
            s = error_summary(errs, traces, res.frames)
            res.extra.update(
                read_noise_dn=read,
                full_well_e=fw,
                blur_px=blur,
                window=window,
                inclination_deg=inc,
                refine=refine,
                bound_deg=s["bound_deg"],
                efficiency=s["efficiency"],
                mean_err_deg=s["mean_err_deg"],
            )
            out.append(res)
    return out


def fusion_cases(rig: Rig, duration_s: float, grid_rate_hz: float = 50.0) -> list[CaseResult]:
    """Drift study: a wandering wrist motion; the incremental encoder at 1,500 fps with missed
    counts (uniform in [-1, 0] per readout and cycle); the grid encoder (this rig, noisy, tracked
    through rendered frames) at ``grid_rate_hz``; fused by
    :func:`gridvision.incremental.fusion.complementary_filter`."""
    from ..encoder.sequence import drive
    from ..encoder.tracking import Tracker
    from ..incremental import fusion
    from ..incremental import model as inc
    from ..motion.trajectory import truth_velocity, wander
    from ..render.frames import rendered

    spec = inc.IncrementalSpec(missed_count_low=-1.0, missed_count_high=0.0)
    traj = wander(duration_s, spec.frame_rate_hz)
    counts = inc.simulate_counts(spec, traj.R_stator_from_rotor, traj.t_s)
    out = []
    t0 = time.perf_counter()
    runs = {m: inc.integrate_counts(spec, counts, mode=m) for m in ("paper", "so3")}
    t_inc = time.perf_counter() - t0
    idx = np.minimum(np.searchsorted(traj.t_s, runs["so3"].t_s), len(traj) - 1)
    R_true = traj.R_stator_from_rotor[idx]
    noisy = rig
    tracker = Tracker(
        noisy, init_R=traj.R_stator_from_rotor[0], init_w_rad_s=truth_velocity(traj.R_stator_from_rotor, traj.t_s)
    )
    step = max(1, int(round(spec.frame_rate_hz / grid_rate_hz)))
    ia = np.arange(0, len(traj), step)
    grid = CaseResult("fusion", f"grid encoder alone, {grid_rate_hz:g} Hz")
    R_abs = np.full((len(ia), 3, 3), np.nan)
    for n, st in enumerate(
        _bar_iter(drive(rendered(noisy, traj, frames=ia), {"grid": tracker}), "fusion: grid encoder", len(ia))
    ):
        i, est = st.frame.index, st.estimates["grid"]
        grid.render_s += st.frame.render_s
        grid.recover_s += st.seconds["grid"]
        err = None
        if est.status == "ok":
            R_abs[n] = est.R_stator_from_rotor
            err = rotation_errors_deg(R_abs[n][None], traj.R_stator_from_rotor[i][None])[0]
        grid.record(est.status, err, est.protection_deg)
    for m, res in runs.items():
        c = CaseResult("fusion", f"incremental alone ({m} integration), {duration_s:g} s", wrong_ok=None)
        e = rotation_errors_deg(res.R_stator_from_rotor(), R_true)
        c.frames = len(e)
        c.has_status = False  # the incremental encoder says nothing about its own poses
        c.errors.add(e)
        c.recover_s = t_inc / 2
        c.extra["final_drift_deg"] = float(e[-1, 0])
        out.append(c)
    out.append(grid)
    a = time.perf_counter()
    R_f = fusion.complementary_filter(runs["so3"].t_s, runs["so3"].R_stator_from_rotor(), traj.t_s[ia], R_abs)
    fused = CaseResult("fusion", f"fused (incremental so3 + grid at {grid_rate_hz:g} Hz)", wrong_ok=None)
    e = rotation_errors_deg(R_f, R_true)
    fused.frames = len(e)
    fused.has_status = False
    fused.errors.add(e)
    fused.recover_s = time.perf_counter() - a + t_inc / 2
    fused.extra["final_drift_deg"] = float(e[-1, 0])
    out.append(fused)
    return out
