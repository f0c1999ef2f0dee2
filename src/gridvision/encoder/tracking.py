"""Orientation recovery from frames, as named stages: predict -> choose window -> measure ->
identify -> solve -> judge.

The library API under ``gridvision recover``.  A :class:`Tracker` holds the state of one image
sequence and turns each frame set into a :class:`PoseEstimate`:

1. **predict**: the pose expected now, from the last two followed estimates (constant angular
   velocity on SO(3)), or the given start; none at the first frame of an absolute run;
2. **choose window**: per sensor, a quarter-frame readout window around the grid element that
   should hold the optical centre (:func:`choose_window`; the full frame without a prediction);
3. **measure**: centre-line points of every grid edge in view, found within the search radius
   r_m of their predicted places (:func:`gridvision.rig.optics.search_radius_px`);
4. **identify**: each point keeps the identity (family, line index) of its prediction -- the
   patent's grid-element tracking generalised to every edge; without a prediction (first frame,
   after a loss, or a start the image contradicts) the pose is *acquired* from junctions
   (:func:`gridvision.encoder.identify.acquire`);
5. **solve**: the least-squares rotation over all points of all sensors (``solver="lsq"``), or
   the patent's closed forms (``solver="patent"``), with a second, narrow measurement pass;
6. **judge** (:mod:`gridvision.encoder.judge`): residuals against the noise the image shows, each
   sensor's own fit against the joint one, the line codes (coded grids, every frame), the
   motion since the last ``ok`` against the rated speed and acceleration, and whether the grid's
   identity is settled (by the start, by codes, or by continuity), and -- for a frame taken as
   one exposure -- whether its even and odd rows show one pose (interlaced video, combing:
   :mod:`gridvision.encoder.combing`).  ``ok`` only when all agree,
   with a protection level (a bound on the error); otherwise ``ambiguous`` (the pose fits but
   its identity is not certain: spin modulo d_beta, another alpha index) or ``lost``, with the
   reason.  ``bad-image`` is for frames that could not be read.

A tracked frame that the judge rejects is re-acquired in the same frame (``reacquire``), so a
wrong start, a loss or a teleport does not end the run.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ..core.conventions import angle_between_rotations, as_rotation_matrix, exp_so3, log_so3, matrix_from_rotvec
from ..core.kernels import (
    angle_between,
    as_matrix,
    element_centre_px,
    extrapolate,
    grid_angles,
    percentile_moved,
    sensor_counts,
    stack_lines2,
)
from ..rig.camera import Camera
from ..rig.optics import cell_px, line_width_px, search_radius_px
from ..rig.spec import ONE_EXPOSURE_MODES, Rig
from ..rig.window import Window
from . import extract, identify, judge, patent, solvers
from .combing import combing_reason, field_fits, site_keys
from .judge import Evidence, Thresholds
from .protection import rig_model
from .refine import REFINE_MODES, PhotometricRefiner, refine_reason
from .symmetry import symmetry_label

__all__ = [
    "RecoverConfig",
    "PoseEstimate",
    "Tracker",
    "search_radius_px",
    "choose_window",
    "observations",
    "STATUSES",
    "cell_px",
    "line_width_px",
    "element_of_centre",
    "extrapolate_pose",
]

STATUSES = ("ok", "ambiguous", "lost", "bad-image")


#: the combing test runs on a tracker's frames until this many of them showed no combing where
#: an interlaced camera would have shown it plainly (Tracker._would_show_combing): the camera is
#: then not interlaced, and its later frames are not tested (the test costs about 0.9 ms a
#: frame pair); a camera does not change its scan mid-run
_PROVEN_FRAMES = 8


@dataclass(frozen=True)
class RecoverConfig:
    """Recovery settings (defaults suit the presets).

    window: "quarter" reads half the rows and half the columns around the predicted element
    (the patent's partial readout), "full" the whole frame.  solver: "lsq" or "patent".
    reacquire: acquire again, in the same frame, when a tracked frame is rejected.

    thresholds: every threshold of the stages, with its reason (:class:`gridvision.encoder.judge.Thresholds`).
    """

    window: str = "quarter"
    solver: str = "lsq"
    frame_dt_s: float | None = None  # frame interval for r_m; None: from the timestamps
    min_points: int = 12
    velocity_prediction: bool = True
    reacquire: bool = True
    thresholds: Thresholds = field(default_factory=Thresholds)
    line_fit: str = "centroid"  # line-centre estimator: centroid (extract) or profile (linefit)
    #: the last step of an ok frame's pose: "none", or "photometric" (a Gauss-Newton alignment of
    #: the windows against the rig's expected image, gridvision.encoder.refine; about 12 ms a
    #: frame set in the quarter window)
    refine: str = "none"
    #: test every ok / ambiguous frame of a rig that is not interlaced for combing (its even and
    #: odd rows fitted on their own: gridvision.encoder.combing; about 0.4 ms a frame pair); False
    #: only for a camera known to expose each frame at once
    combing: bool = True

    def __post_init__(self):
        if self.window not in ("quarter", "full"):
            raise ValueError(f"window must be 'quarter' or 'full', got {self.window!r}")
        if self.line_fit not in ("centroid", "profile"):
            raise ValueError(f"line_fit must be 'centroid' or 'profile', got {self.line_fit!r}")
        if self.refine not in REFINE_MODES:
            raise ValueError(f"refine must be one of {', '.join(REFINE_MODES)}, got {self.refine!r}")
        if self.solver not in ("lsq", "patent"):
            raise ValueError(f"solver must be 'lsq' or 'patent', got {self.solver!r}")


@dataclass(frozen=True)
class PoseEstimate:
    """One frame's result.

    ``R_stator_from_rotor`` (3, 3) is None unless status is ok or ambiguous.  ``protection_deg``
    bounds the total rotation error of an ok frame; of an ambiguous one, the error modulo its
    ambiguity (NaN otherwise).  ``identity`` says what
    settled the grid's identity: ``init`` (the given start), ``codes``, ``continuity`` (tracked
    from an ok frame within the rated motion), or ``""`` (not settled).
    """

    status: str
    reason: str = ""
    R_stator_from_rotor: np.ndarray | None = None
    residual_px: float = float("nan")
    std_deg: tuple[float, float, float] = (float("nan"),) * 3
    points: dict = field(default_factory=dict)  # sensor -> line points used
    nodes: dict = field(default_factory=dict)  # sensor -> nodes found
    windows: dict = field(default_factory=dict)  # sensor -> Window read
    elements: dict = field(default_factory=dict)  # sensor -> (k, j) element of the optical centre
    spin_ambiguity_deg: float = 0.0  # > 0: spin known modulo this
    solver: str = "lsq"
    protection_deg: float = float("nan")  # ok frames: bound on the total rotation error (deg)
    identity: str = ""
    evidence: Evidence | None = None
    symmetry: str = ""  # ambiguous: the set the pose is right modulo (gridvision.encoder.symmetry)
    #: an ok frame with RecoverConfig.refine asked: "photometric" (the pose refined), or
    #: "skipped: why"; "" when not asked or the frame is not ok
    refine: str = ""
    refine_shift_deg: float = float("nan")  # refined: angle from the solver's pose to the refined one

    @property
    def rotation(self):
        """``R_stator_from_rotor`` as a :class:`scipy.spatial.transform.Rotation` (None when the
        frame has no pose)."""
        if self.R_stator_from_rotor is None:
            return None
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(self.R_stator_from_rotor)

    @property
    def quat_wxyz(self) -> np.ndarray | None:
        """``R_stator_from_rotor`` as a unit quaternion ``(4,)`` (w, x, y, z), w >= 0; None without a pose."""
        if self.R_stator_from_rotor is None:
            return None
        q = self.rotation.as_quat()  # scipy: (x, y, z, w)
        q = np.array([q[3], q[0], q[1], q[2]])
        return q if q[0] >= 0 else -q


# --------------------------------------------------------------------------- helpers


def _frame_at_the_door(camera: Camera, value) -> tuple[np.ndarray, Window]:
    """(image, Window) of one sensor's frame, checked: a bare array is a whole frame."""
    name = camera.name
    if isinstance(value, tuple) and len(value) == 2 and isinstance(value[1], Window):
        img, win = value
    elif isinstance(value, np.ndarray):
        img, win = value, Window.full(camera.width_px, camera.height_px)
    else:
        raise ValueError(f"sensor {name}: expected an image array or (image, Window), got {type(value).__name__}")
    img = np.asarray(img)
    if img.ndim != 2:
        raise ValueError(
            f"sensor {name}: expected a 2-D grey image, got shape {img.shape} (convert colour "
            f"frames with gridvision.io.read_frame)"
        )
    win.check_fits(camera.width_px, camera.height_px, f"sensor {name}: window")
    if img.shape != win.shape:
        raise ValueError(
            f"sensor {name}: image of {img.shape[1]} x {img.shape[0]} px (columns x rows) for a "
            f"window of {win.shape[1]} x {win.shape[0]} px ({win}); a whole frame of this sensor is "
            f"{camera.width_px} x {camera.height_px} px"
        )
    return img, win


def choose_window(rig: Rig, camera: Camera, R: np.ndarray | None, policy: str, available: Window) -> Window:
    """Rows n..m, columns j..k to read: centred on the grid element that holds the optical
    centre under the predicted pose (quarter policy), or the whole available area."""
    if policy == "full" or R is None:
        return available
    g = rig.grid
    # the element's centre (rotor grid angles of q, floored to the element), projected
    cu, cv = element_centre_px(
        camera.q_stator,
        as_matrix(R),
        math.radians(g.d_alpha_deg),
        math.radians(g.d_beta_deg),
        float(rig.radius_mm),
        extract.kernel_camera(camera),
    )
    cu = min(max(cu, 0.0), camera.width_px - 1.0)
    cv = min(max(cv, 0.0), camera.height_px - 1.0)
    h, w = camera.height_px // 2, camera.width_px // 2
    r0 = min(max(round(cv - h / 2), available.row0), max(available.row0, available.row1 - h + 1))
    c0 = min(max(round(cu - w / 2), available.col0), max(available.col0, available.col1 - w + 1))
    return Window(r0, min(r0 + h - 1, available.row1), c0, min(c0 + w - 1, available.col1))


def observations(lines: dict, rig: Rig) -> solvers.LineObservations:
    """Stack line points of all sensors (sphere directions, px scales, edges) for the fit."""
    lps = [lp for _, lp in lines.values()]
    if not lps or sum(len(lp) for lp in lps) == 0:
        z = np.zeros(0)
        zi = z.astype(int)
        return solvers.LineObservations(np.zeros((0, 3)), zi, zi, z, zi, zi, z)
    if len(lps) == 1:
        lp = lps[0]
        return solvers.LineObservations(
            lp.d_stator, lp.family, lp.index, lp.mm_per_px, np.zeros(len(lp), np.int64), lp.edge, lp.frac
        )
    if len(lps) == 2:  # the patent's two sensors: one compiled copy
        f, i = np.ascontiguousarray, np.int64
        return solvers.LineObservations(
            *stack_lines2(
                *(
                    a
                    for lp in lps
                    for a in (
                        f(lp.d_stator, float),
                        f(lp.family, i),
                        f(lp.index, i),
                        f(lp.mm_per_px, float),
                        f(lp.edge, i),
                        f(lp.frac, float),
                    )
                )
            )
        )
    return solvers.LineObservations(
        np.concatenate([lp.d_stator for lp in lps]),
        np.concatenate([lp.family for lp in lps]),
        np.concatenate([lp.index for lp in lps]),
        np.concatenate([lp.mm_per_px for lp in lps]),
        np.concatenate([np.full(len(lp), s) for s, lp in enumerate(lps)]),
        np.concatenate([lp.edge for lp in lps]),
        np.concatenate([lp.frac for lp in lps]),
    )


def element_of_centre(rig: Rig, camera: Camera, R: np.ndarray) -> tuple[int, int]:
    """Grid element (k, j) holding the optical centre: alpha in [k, k+1) d_alpha, beta in
    [j, j+1) d_beta (patent FIG. 2C-2D)."""
    a, b = grid_angles(camera.q_stator, as_matrix(R))
    return (
        int(math.floor(a / math.radians(rig.grid.d_alpha_deg))),
        int(math.floor(b / math.radians(rig.grid.d_beta_deg))),
    )


def extrapolate_pose(hist: list, t_s: float) -> np.ndarray:
    """R_stator_from_rotor ``(3, 3)`` at ``t_s`` (s) by constant angular velocity from the last
    two ``(t_s, R, ...)`` entries of ``hist`` (the last pose when there is one, or no time
    between them)."""
    t1, R1 = hist[-1][0], hist[-1][1]
    if len(hist) < 2:
        return R1
    t0, R0 = hist[-2][0], hist[-2][1]
    if not t1 > t0:
        return R1
    R, ok = extrapolate(as_matrix(R0), as_matrix(R1), float(t0), float(t1), float(t_s))
    if ok:
        return R
    w = log_so3(R1 @ R0.T) / (t1 - t0)  # a relative rotation near pi: scipy's log
    return exp_so3(w * (t_s - t1)) @ R1


@dataclass
class _Candidate:
    """A solved frame before the judge: the estimate fields plus the fit's evidence."""

    est: PoseEstimate
    fit: solvers.FitResult | None = None
    obs: solvers.LineObservations | None = None
    lines: dict | None = None
    residuals: np.ndarray | None = None  # (n,) px of every point under the estimate
    inlier: np.ndarray | None = None  # (n,) bool
    pl_rad: float = float("inf")  # the solver's protection level
    spin_check: float = float("nan")  # patent, two sensors: |spin from Q1 - spin from Q2| (rad)

    @property
    def solved(self) -> bool:
        """Whether a solver produced an estimate to judge."""
        return self.residuals is not None

    source: str = "track"  # track | init | acquired
    ambiguity_deg: float = 0.0
    ambiguity_why: str = ""
    codes_acc: object = None  # CodeEvidence accumulated including this frame
    frames: dict | None = None  # the frame set it was solved from
    snapped: bool = False  # an acquisition settled by continuity


_RANK = {"ok": 0, "ambiguous": 1, "lost": 2, "bad-image": 3}


# --------------------------------------------------------------------------- the tracker


class Tracker:
    """Recovers a sequence frame by frame.

    Parameters
    ----------
    rig : Rig
        The only thing recovery knows about the frames.
    config : RecoverConfig
    init_R : (3, 3) array, optional
        Known starting orientation (``--init truth`` or a quaternion); None acquires the first
        frame absolutely.  A start that the first frame contradicts is dropped and the frame is
        acquired instead.
    init_w_rad_s : (3,) array, optional
        The start's angular velocity (stator frame, rad/s) when known: zero for a joint at rest
        (``--start-at-rest``), the truth's for ``--init truth``.  Then the first steps' motion is
        bounded by the rated acceleration from it; without it, by the rated speed, which at a
        low frame rate leaves a plain grid's identity unsettled (a one-cell jump is possible).
    """

    def __init__(
        self,
        rig: Rig,
        config: RecoverConfig | None = None,
        init_R: np.ndarray | None = None,
        init_w_rad_s: np.ndarray | None = None,
    ):
        self.rig = rig
        self.config = config or RecoverConfig()
        self.th = self.config.thresholds
        self.cameras = {c.name: c for c in rig.cameras}
        # a matrix or a scipy Rotation, validated (shape, orthonormal, det +1)
        self._init = None if init_R is None else as_matrix(as_rotation_matrix(init_R, "init_R"))
        self._follow: list = []  # (t, R) of the last estimates tracking follows
        self._ok: list = []  # (t, R, protection rad) of the last ok frames
        self._identity = ""  # what settled the identity of the followed poses
        self._ambiguity = 0.0  # deg, while the identity is not settled
        self._why = ""
        self._codes = None  # accumulated CodeEvidence of the followed identity
        self._elements: dict = {}
        self._init_w = None if init_w_rad_s is None or init_R is None else np.asarray(init_w_rad_s, float)
        self._start_w = None  # velocity of the single followed pose when it is the start
        self._motion_faults = 0  # frames running rejected for a motion beyond the ratings
        # per-rig constants of the stages (computed once: the per-frame loop runs at kHz)
        self._line_px = {n: line_width_px(rig, c) for n, c in self.cameras.items()}
        self._cell_px = {n: cell_px(rig, c) for n, c in self.cameras.items()}
        self._da, self._db = math.radians(rig.grid.d_alpha_deg), math.radians(rig.grid.d_beta_deg)
        self._n_beta = rig.grid.n_beta_lines
        self._speed_rad_s = math.radians(rig.rated_speed_deg_s)
        self._accel_rad_s2 = math.radians(rig.rated_accel_deg_s2)
        self._search_memo: tuple = (None, None)  # (frame interval, search radius per sensor)
        self._ref_memo: tuple | None = None  # the last _reference and what it was of
        self._rig_model = rig_model(rig)  # the rig file's uncertainty (None: exact rig)
        self._amb_run = 0  # ambiguous frames running (alpha cells it may slip)
        # frames taken as one exposure are tested for combing; fields of interlaced video are not,
        # nor the frames of a camera declared progressive
        self._one_exposure = self.config.combing and all(s.interlaced == "none" for s in rig.sensors)
        self._one_exposure_proofs = 0  # frames whose fields agreed while moving fast (_PROVEN_FRAMES)
        self._refiner = PhotometricRefiner(rig) if self.config.refine == "photometric" else None
        self._fields = any(s.interlaced not in ONE_EXPOSURE_MODES for s in rig.sensors)

    # ------------------------------------------------------------------ predict
    def predict(self, t_s: float) -> np.ndarray | None:
        """The predict stage's pose (read-only; call before :meth:`step` of the frame at ``t_s``
        s): R_stator_from_rotor ``(3, 3)`` -- the start, or the followed poses extrapolated at
        constant angular velocity -- or None when the frame will be acquired."""
        R = self._predict(t_s)
        return None if R is None else np.array(R)

    def _predict(self, t_s: float) -> np.ndarray | None:
        if self._init is not None:
            return self._init
        if not self._follow:
            return None
        return self._reference(self._follow, t_s)[0]

    def _element(self, name: str, R: np.ndarray) -> tuple[int, int]:
        """:func:`element_of_centre` of one sensor (with the tracker's constants)."""
        a, b = grid_angles(self.cameras[name].q_stator, R)
        return int(math.floor(a / self._da)), int(math.floor(b / self._db))

    def _dt(self, t_s: float) -> float:
        if self.config.frame_dt_s is not None:
            return self.config.frame_dt_s
        if self._follow:
            return max(t_s - self._follow[-1][0], 1e-6)
        return 1.0 / 30.0

    # ------------------------------------------------------------------ the step
    def step(self, frames: dict, t_s: float = 0.0) -> PoseEstimate:
        """Recover one frame set.

        ``frames``: sensor name -> (image array as read, Window that the image covers), or the
        bare image array of a whole frame.  A sensor may be missing (its frame was bad); recovery
        then uses the others.  An unknown sensor, an image that is not 2-D, a window that does not
        lie on the sensor or an image whose shape is not the window's is refused (ValueError
        naming the sensor and the sizes).
        """
        unknown = [n for n in frames if n not in self.cameras]
        if unknown:
            raise ValueError(
                f"frames for sensor {unknown[0]!r}, which rig {self.rig.name!r} does not have "
                f"(sensors: {', '.join(self.cameras)})"
            )
        frames = {n: _frame_at_the_door(self.cameras[n], v) for n, v in frames.items()}
        prior = self._predict(t_s)
        cand = None
        if prior is not None:
            dt = self._dt(t_s)
            if self._search_memo[0] != dt:
                self._search_memo = (
                    dt,
                    {
                        n: search_radius_px(self.rig, c, dt, self.th.search_margin_px, self.th.search_cap_cells)[0]
                        for n, c in self.cameras.items()
                    },
                )
            search = self._search_memo[1]
            cand = self._solve(frames, prior, search, tracking=True)
            cand.source = "init" if self._init is not None else "track"
            cand.frames = frames
            est = self._judge(cand, t_s)
            # a frame lost to the rig file's uncertainty alone: its image evidence held, and an
            # acquisition is judged against the same rig (it cannot do better; it cost 50-100 ms)
            if est.status != "lost" or not self.config.reacquire or judge.rig_limited(est.reason):
                return self._commit(cand, est, t_s, frames)
        acq = self._acquire(frames, t_s)
        est_acq = self._judge(acq, t_s) if acq.solved else acq.est
        if (
            cand is None
            or _RANK[est_acq.status] < _RANK[est.status]
            or (_RANK[est_acq.status] == _RANK[est.status] and not cand.solved)
        ):
            return self._commit(acq, est_acq, t_s, frames)
        return self._commit(cand, est, t_s, frames)

    def _refined(self, est: PoseEstimate, frames: dict) -> PoseEstimate:
        """An ok estimate after the configured refinement (gridvision.encoder.refine): the
        refined pose with the protection level ``PL + |shift|``, or the solver's pose with the
        reason it was kept."""
        if self._refiner is None or est.status != "ok":
            return est
        if self._fields:
            return dataclasses.replace(est, refine="skipped: the fields of interlaced video are not modelled")
        ref = self._refiner(frames, est.windows, est.R_stator_from_rotor)
        pl = math.radians(est.protection_deg)
        why = refine_reason(ref, pl)
        if why:
            return dataclasses.replace(est, refine="skipped: " + why)
        std = tuple(math.degrees(math.sqrt(max(v, 0.0))) for v in np.diag(ref.cov_stator_rad2))
        return dataclasses.replace(
            est,
            R_stator_from_rotor=ref.R_stator_from_rotor,
            protection_deg=math.degrees(pl + ref.shift_rad),
            std_deg=std,
            refine="photometric",
            refine_shift_deg=math.degrees(ref.shift_rad),
        )

    # ------------------------------------------------------------------ measure
    def _measure(self, frames, R, search, windows=None):
        lines = {}
        used = {}
        for name, cam in self.cameras.items():
            if name not in frames:
                continue
            img, avail = frames[name]
            w = windows[name] if windows else choose_window(self.rig, cam, R, self.config.window, avail)
            # the window is read in place from the frame as read (raw DN)
            lines[name] = (
                cam,
                extract.measure_lines(
                    img,
                    w,
                    cam,
                    R,
                    self.rig.grid,
                    self.rig.radius_mm,
                    search[name],
                    self._line_px[name],
                    self.th.min_contrast,
                    self.th.faint_fraction,
                    image_window=avail,
                    bit_depth=cam.spec.bit_depth,
                ),
            )
            if self.config.line_fit == "profile":  # issue 20 prototype: fit the pixel-integrated profile
                from .linefit import refine_lines

                lines[name] = (
                    cam,
                    refine_lines(
                        img,
                        w,
                        lines[name][1],
                        cam,
                        self.rig.radius_mm,
                        self._line_px[name],
                        self.rig.blur.defocus_sigma_px,
                        image_window=avail,
                        bit_depth=cam.spec.bit_depth,
                    ),
                )
            used[name] = w
        return lines, used

    # ------------------------------------------------------------------ identify (acquisition)
    def _acquire(self, frames, t_s) -> _Candidate:
        acq = identify.acquire(self.rig, self.cameras, frames, self.th)
        if acq.R_stator_from_rotor is None:
            return _Candidate(PoseEstimate("lost", acq.reason, solver=self.config.solver), source="acquired")
        search = {n: self.th.acquire_search_cells * cell_px(self.rig, c) for n, c in self.cameras.items()}
        # refine the best hypothesis and its close rivals (other alpha indices); the fit
        # residual decides, and a near tie stays ambiguous
        tries = [self._solve(frames, R, search, tracking=False) for R in (acq.R_stator_from_rotor, *acq.alternatives)]
        tries.sort(key=lambda c: (c.est.status != "ok", c.est.residual_px))
        best = tries[0]
        best.source, best.frames = "acquired", frames
        best.ambiguity_deg, best.ambiguity_why = acq.spin_ambiguity_deg, acq.reason
        others = [c for c in tries[1:] if c.est.status == "ok"]
        if (
            best.est.status == "ok"
            and others
            and others[0].est.residual_px
            < (self.th.acquire_rival_factor * best.est.residual_px + self.th.acquire_rival_px)
        ):
            best.ambiguity_deg = max(best.ambiguity_deg, self.rig.grid.d_beta_deg)
            best.ambiguity_why = (
                f"another alpha index fits nearly as well (residual "
                f"{others[0].est.residual_px:.3f} vs {best.est.residual_px:.3f} px)"
            )
        elif best.ambiguity_why.startswith("another alpha index"):
            # the refined fits told the alpha indices apart: the spin is as the codes left it
            sym = identify.spin_symmetry_deg(self.rig.grid)
            settled = acq.codes is not None and acq.codes.verdict(self.th) == "confirm"
            best.ambiguity_deg = (
                (sym if sym < 360.0 else 0.0) if settled else max(sym if sym < 360 else 0.0, self.rig.grid.d_beta_deg)
            )
            best.ambiguity_why = (
                ""
                if best.ambiguity_deg == 0
                else f"plain grid acquired without a start: spin known modulo {sym:g} deg"
                if acq.codes is None
                else "line codes read but not conclusive"
            )
        return best

    # ------------------------------------------------------------------ solve
    def _solve(self, frames, prior, search, tracking: bool) -> _Candidate:
        """Measure around ``prior``, identify by it, and solve with the configured solver."""
        if self.config.solver == "patent":
            return self._solve_patent(frames, prior, search, tracking)
        return self._solve_lsq(frames, prior, search, tracking)

    def _identity_limit(self, lines) -> float:
        """A line found farther than this (px) from its predicted place may be its neighbour
        (the grid is periodic): beyond a third of a cell the identities are not certain."""
        return self.th.identity_limit_cells * min(self._cell_px[n] for n in lines)

    def _moved_too_far(self, moved_px: float, lines, used, residual=float("nan")) -> _Candidate | None:
        limit = self._identity_limit(lines)
        if moved_px <= limit:
            return None
        return _Candidate(
            PoseEstimate(
                "lost",
                f"lines moved {moved_px:.1f} px from their predicted places, more than "
                f"{self.th.identity_limit_cells:g} of a grid cell ({limit:.1f} px): their identity is not certain",
                windows=used,
                solver=self.config.solver,
                residual_px=residual,
            )
        )

    def _solve_lsq(self, frames, prior, search, tracking: bool) -> _Candidate:
        """Least squares over all line points of all sensors (:func:`gridvision.encoder.solvers.fit_rotation`)."""
        cfg = self.config
        lines, used = self._measure(frames, prior, search)
        obs = observations(lines, self.rig)
        if len(obs) < cfg.min_points:
            return _Candidate(
                PoseEstimate(
                    "lost",
                    f"only {len(obs)} line points found near their predicted places",
                    windows=used,
                    solver=cfg.solver,
                )
            )
        fit = solvers.fit_rotation(
            prior, obs, self.rig.grid, self.rig.radius_mm, huber_px=self.th.huber_px, outlier_px=self.th.outlier_px
        )
        # how far the lines moved from their predicted places (robust: 90th percentile over
        # the inliers, so a stray point does not count)
        moved_px = float(percentile_moved(fit.residuals_px, fit.initial_residuals_px, fit.inlier, 90.0))
        if tracking:
            far = self._moved_too_far(moved_px, lines, used, fit.residual_px)
            if far is not None:
                return far
        if moved_px > self.th.second_pass_px or not tracking:
            # a second, narrow pass centred on the refined pose when the prediction was far off
            lines, used = self._measure(
                frames, fit.R_stator_from_rotor, {n: self.th.narrow_search_px for n in search}, used
            )
            obs = observations(lines, self.rig)
            if len(obs) < cfg.min_points:
                return _Candidate(
                    PoseEstimate(
                        "lost", f"only {len(obs)} line points on the second pass", windows=used, solver=cfg.solver
                    )
                )
            fit = solvers.fit_rotation(
                fit.R_stator_from_rotor,
                obs,
                self.rig.grid,
                self.rig.radius_mm,
                huber_px=self.th.huber_px,
                outlier_px=self.th.outlier_px,
            )
        R = fit.R_stator_from_rotor
        n_in = int(np.count_nonzero(fit.inlier))
        cov = fit.cov_stator_rad2
        std = tuple(math.degrees(math.sqrt(max(float(cov[i, i]), 0.0))) for i in range(3))
        points, nodes = sensor_counts(
            obs.family, obs.index, obs.edge, obs.frac, obs.sensor, fit.inlier, len(lines), self._n_beta, 3
        )
        base = dict(
            windows=used,
            elements={n: self._element(n, R) for n in lines},
            solver=cfg.solver,
            std_deg=std,
            points=dict(zip(lines, points.tolist())),
            nodes=dict(zip(lines, nodes.tolist())),
        )
        pl = (
            judge.protection_rad(fit.H_rotor, fit.residuals_px, self.th, fit.inlier)
            if fit.H_rotor is not None
            else float("inf")
        )
        if n_in < cfg.min_points:
            return _Candidate(
                PoseEstimate("lost", f"only {n_in} inlier line points", residual_px=fit.residual_px, **base),
                fit,
                obs,
                lines,
            )
        return _Candidate(
            PoseEstimate("ok", "", R, fit.residual_px, **base),
            fit,
            obs,
            lines,
            residuals=fit.residuals_px,
            inlier=fit.inlier,
            pl_rad=pl,
        )

    def _solve_patent(self, frames, prior, search, tracking: bool) -> _Candidate:
        """The patent's method (:mod:`gridvision.encoder.patent`): nodes searched within r_m of their
        predicted places, the element tracked, the closed forms for shaft and spin, a second
        narrow pass around the closed forms' own estimate -- no least-squares step."""
        cfg, rig = self.config, self.rig

        def measure(R, srch, windows=None):
            lines, used = self._measure(frames, R, srch, windows)
            nodes = {n: extract.nodes_from_lines(lp, cam, R, rig.grid, rig.radius_mm) for n, (cam, lp) in lines.items()}
            sol = patent.solve(rig, self.cameras, nodes, lines, R, self.th.bias_px, self.th.protection_k)
            return lines, used, nodes, sol

        lines, used, nodes, sol = measure(prior, search)
        if sol.R_stator_from_rotor is None and "nodes" in sol.reason and cfg.window != "full":
            # the quarter window may cut the element's nodes off (they need sites on both sides):
            # read the whole available frame instead (its readout rate is reported as such)
            lines, used, nodes, sol = measure(prior, search, {n: a for n, (_, a) in frames.items()})
        obs = observations(lines, rig)
        if len(obs) < cfg.min_points:
            return _Candidate(
                PoseEstimate(
                    "lost",
                    f"only {len(obs)} line points found near their predicted places",
                    windows=used,
                    solver=cfg.solver,
                )
            )
        off = np.abs(np.concatenate([lp.offset_px for _, lp in lines.values()]))
        moved_px = float(np.percentile(off, 90)) if len(off) else float("inf")
        if tracking:
            far = self._moved_too_far(moved_px, lines, used)
            if far is not None:
                return far
        if sol.R_stator_from_rotor is not None and (moved_px > self.th.second_pass_px or not tracking):
            # the second, narrow pass around the closed forms' own estimate
            lines, used, nodes, sol = measure(
                sol.R_stator_from_rotor, {n: self.th.narrow_search_px for n in search}, used
            )
            obs = observations(lines, rig)
        base = dict(windows=used, solver=cfg.solver, nodes={n: len(v) for n, v in nodes.items()})
        if sol.R_stator_from_rotor is None or len(obs) < cfg.min_points:
            return _Candidate(
                PoseEstimate("lost", f"patent solver: {sol.reason or 'too few line points'}", **base),
                obs=obs,
                lines=lines,
            )
        R = sol.R_stator_from_rotor
        # judged by every line point it must explain (evaluated, not fitted)
        r = solvers.residuals_px(R, obs, rig.grid, rig.radius_mm)
        inl = np.abs(r) < self.th.outlier_px
        rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("inf")
        # the element of each optical centre as the patent infers it (FIG. 2D: alpha_Q, beta_Q
        # against the element's node values)
        base.update(
            elements={n: sol.elements.get(n, element_of_centre(rig, self.cameras[n], R)) for n in lines},
            points={n: int((inl & (obs.sensor == s)).sum()) for s, n in enumerate(lines)},
        )
        return _Candidate(
            PoseEstimate("ok", "", R, rms, **base),
            None,
            obs,
            lines,
            residuals=r,
            inlier=inl,
            pl_rad=sol.protection_rad,
            spin_check=sol.spin_disagreement_rad,
        )

    # ------------------------------------------------------------------ judge
    def _judge(self, cand: _Candidate, t_s: float) -> PoseEstimate:
        """Gather the evidence of a solved candidate and give its status (module docstring)."""
        if cand.est.status != "ok" or not cand.solved:
            return cand.est
        if cand.source == "acquired" and cand.ambiguity_deg > 0 and self._ok:
            self._snap_to_continuity(cand, t_s)
        est, obs = cand.est, cand.obs
        th = self.th
        # residuals against the scatter along each edge
        scatter, residual, _ = judge.edge_scatter_px(
            cand.residuals, obs.sensor, obs.family, obs.index, obs.edge, obs.frac, cand.inlier
        )
        if not math.isfinite(residual):
            residual = est.residual_px  # no edge with enough sites: judged by the floor alone
        pl = cand.pl_rad
        # the rig file's own uncertainty propagated through this pose (gridvision.encoder.protection)
        rig_pl = (
            0.0
            if self._rig_model is None
            else self._rig_model.term_rad(est.R_stator_from_rotor, cand.lines, cand.inlier, th.protection_k)
        )
        pl = pl + rig_pl
        sensors = self._sensor_paths(cand, pl)
        R = est.R_stator_from_rotor
        # does this step alone keep a settled identity (continuity from the followed poses)?
        continuous = bool(
            cand.source in ("track", "init")
            and self._follow
            and self._continuity_settles(self._follow, R, t_s, self._cell_deg())
        )
        codes = self._codes_verdict(cand, R, continuous)
        # motion since the last ok frame
        motion, allowed = float("nan"), float("nan")
        if self._ok and cand.source != "init":
            motion, allowed = self._motion(R, t_s, pl)
        known, why, ident = self._identity_of(cand, codes, t_s, continuous)
        status, reason = judge.verdict(
            residual_px=residual,
            scatter_px=scatter,
            sensors=sensors,
            codes=codes,
            motion_rad=motion,
            motion_allowed_rad=allowed,
            identity_known=known,
            identity_why=why,
            th=th,
            protection_rad_=pl,
            rig_rad_=rig_pl,
        )
        evidence = Evidence(
            residual,
            scatter,
            tuple((n, math.degrees(d), math.degrees(a)) for n, d, a in sensors),
            codes,
            math.degrees(motion),
            math.degrees(allowed),
            ident if known else "",
            continuous,
            math.degrees(rig_pl),
        )
        if (
            status in ("ok", "ambiguous")
            and self._one_exposure
            and cand.frames
            and self._one_exposure_proofs < _PROVEN_FRAMES
        ):
            # a frame taken as one exposure: its two fields must agree (gridvision.encoder.combing)
            check = self._field_check(cand, R)
            if check is not None and check.combed:
                status, reason = "lost", combing_reason(check, self.th.combing_fraction)
            elif check is not None and self._would_show_combing(R, t_s, check.allowed_rad):
                self._one_exposure_proofs += 1
        status, reason, amb, sym_set = self._ambiguity_of(cand, status, reason, scatter)
        usable = status in ("ok", "ambiguous")
        return PoseEstimate(
            status=status,
            reason=reason,
            R_stator_from_rotor=R if usable else None,
            residual_px=est.residual_px,
            std_deg=est.std_deg,
            points=est.points,
            nodes=est.nodes,
            windows=est.windows,
            elements=est.elements,
            spin_ambiguity_deg=amb,
            solver=est.solver,
            protection_deg=math.degrees(pl) if usable else float("nan"),
            identity=ident if known else "",
            evidence=evidence,
            symmetry=sym_set,
        )

    def _would_show_combing(self, R, t_s: float, allowed_rad: float) -> bool:
        """Whether this frame's motion would have shown combing well past ``allowed_rad`` had the
        camera been interlaced: the rotor turned more than 8 times the allowance since the last
        followed pose, and two fields lie at least a quarter of a frame interval apart (RS-170:
        half), so they would have disagreed by more than twice it."""
        if not self._follow:
            return False
        t_prev, R_prev = self._follow[-1]
        if not t_s > t_prev:
            return False
        return bool(angle_between_rotations(R, R_prev) > 8.0 * allowed_rad)

    def _field_check(self, cand: _Candidate, R):
        """The even-row and odd-row fields of the candidate's frames fitted on their own
        (:func:`gridvision.encoder.combing.field_fits`); None without the evidence."""
        frames = {n: v for n, v in cand.frames.items() if n in cand.est.windows}
        if not frames:
            return None
        lines = cand.lines or {}
        # the sites the frame's own fit kept (observations stack the sensors in cand.lines' order)
        keep, at = {}, 0
        inlier = cand.inlier
        if inlier is None or len(inlier) != sum(len(lp) for _, lp in lines.values()):
            inlier = np.ones(sum(len(lp) for _, lp in lines.values()), bool)
        for n, (_, lp) in lines.items():
            keep[n] = np.sort(site_keys(lp)[inlier[at : at + len(lp)]])
            at += len(lp)

        def fields(search):
            return field_fits(
                frames,
                cand.est.windows,
                self.cameras,
                R,
                self.rig.grid,
                self.rig.radius_mm,
                search,
                self._line_px,
                self.th,
                self.config.min_points,
                lambda lines: observations(lines, self.rig),
                keep if lines else None,
            )

        # the narrow pass's search first (the fields lie within a pixel or two of the frame's
        # fit); when a field finds too few sites there (a wide, blurred line's profile needs its
        # background; strong combing moves the fields' lines apart), the search the frame's own
        # measurement used (r_m), or the widest tracking uses (0.4 cell)
        check = fields({n: self.th.narrow_search_px for n in frames})
        if check is None:
            memo = self._search_memo[1] if cand.source != "acquired" and self._search_memo[1] else {}
            check = fields({n: memo.get(n, self.th.search_cap_cells * self._cell_px[n]) for n in frames})
        return check

    def _sensor_paths(self, cand: _Candidate, pl: float) -> list:
        """The judge's independent paths as (name, disagreement rad, allowed rad): spin and sensors."""
        # two independent paths: each sensor's own fit against the joint one (least squares),
        # the spin from Q1 against the spin from Q2 (the patent's closed forms)
        fit, obs, th = cand.fit, cand.obs, self.th
        sensors = []
        names = list(cand.lines)
        if math.isfinite(cand.spin_check):
            sensors.append(("Q2's spin (patent eq. 8 on Q2)", cand.spin_check, 2.0 * pl))
        if fit is not None and len(names) > 1:
            n_pts, dis, own_pl = judge.sensor_evidence_rad(
                fit.R_stator_from_rotor,
                obs.d_stator,
                obs.family,
                obs.index,
                obs.mm_per_px,
                obs.sensor,
                fit.inlier,
                len(names),
                self._da,
                self._db,
                self.rig.radius_mm,
                th,
            )
            for s, name in enumerate(names):
                if n_pts[s] < th.min_sensor_points:
                    continue
                sensors.append((name, float(dis[s]), float(own_pl[s]) + pl))
        return sensors

    def _codes_verdict(self, cand: _Candidate, R, continuous: bool) -> str:
        """The line codes' verdict on R ("n/a" on an uncoded grid); sets ``cand.codes_acc``."""
        # the line codes: this frame's, accumulated over a continuous tracked run, and -- when
        # neither settles an identity that continuity does not -- read over the whole frames
        th, rig = self.th, self.rig
        grid = rig.grid
        codes = "n/a"
        ev = None if grid.coding.kind == "none" else identify.code_evidence([lp for _, lp in cand.lines.values()], grid)
        if ev is not None:
            codes = ev.verdict(th)
            if cand.source == "track" and self._codes is not None and continuous:
                ev = self._codes + ev
                if codes != "contradict":
                    acc = ev.verdict(th)
                    if acc == "contradict" or (codes == "inconclusive" and acc == "confirm"):
                        codes = acc
            if (
                codes == "inconclusive"
                and cand.source == "track"
                and not (self._identity and continuous)
                and cand.frames is not None
            ):
                codes = identify.read_codes(rig, self.cameras, cand.frames, R).verdict(th)
        cand.codes_acc = ev
        return codes

    def _ambiguity_of(self, cand: _Candidate, status: str, reason: str, scatter) -> tuple[str, str, float, str]:
        """(status, reason, spin ambiguity deg, symmetry set) once an ambiguous verdict is checked."""
        est, th, grid = cand.est, self.th, self.rig.grid
        amb, sym_set = 0.0, ""
        if status == "ambiguous":
            amb = cand.ambiguity_deg or self._ambiguity or grid.d_beta_deg
            # a promise too: only with the evidence an ok frame needs, identity apart
            weak = judge.ambiguous_evidence_fault(est.points, est.nodes, scatter, th, est.residual_px)
            if weak:
                status, reason, amb = "lost", weak, 0.0
            else:
                sym_set = symmetry_label(reason, amb, grid, self._amb_run + 1 if cand.source == "track" else 1)
        return status, reason, amb, sym_set

    def _reference(self, hist: list, t_s: float):
        """The pose ``hist`` predicts at t_s, with what the motion bound needs: (R_pred, dt,
        dt_velocity, have_velocity).  A single entry from a start with a known velocity
        (``init_w_rad_s``) extrapolates that velocity, known exactly (dt_velocity 0).  The
        predict, continuity and motion checks of one frame ask for the same poses: the last
        answer is kept (its entries are held, so their identities cannot be reused)."""
        last = hist[-1]
        prev = hist[-2] if len(hist) >= 2 else None
        R0, t0 = (None, None) if prev is None else (prev[1], prev[0])
        m = self._ref_memo
        if (
            m is not None
            and m[0] is last[1]
            and m[2] is R0
            and m[4] is self._start_w
            and m[1] == last[0]
            and m[3] == t0
            and m[5] == t_s
        ):
            return m[6]
        out = self._reference_of(hist, t_s)
        self._ref_memo = (last[1], last[0], R0, t0, self._start_w, t_s, out)
        return out

    def _reference_of(self, hist: list, t_s: float):
        have_v = len(hist) >= 2 and self.config.velocity_prediction
        R_pred = extrapolate_pose(hist if have_v else hist[-1:], t_s)
        dt = max(t_s - hist[-1][0], 0.0)
        dt12 = hist[-1][0] - hist[-2][0] if have_v else 0.0
        if not have_v and len(hist) == 1 and self._start_w is not None:
            R_pred = exp_so3(self._start_w * dt) @ hist[-1][1]
            have_v = True
        return R_pred, dt, dt12, have_v

    def _bound(self, dt, dt12, have_v) -> float:
        return judge.motion_allowance_rad(dt, self._speed_rad_s, self._accel_rad_s2, have_v, self.th, dt12)

    def _motion(self, R, t_s, pl) -> tuple[float, float]:
        """Angle of R from the pose the last ok frames predict, and what the rated motion allows
        (plus the protection levels of both ends and of the velocity estimate)."""
        R_pred, dt, dt12, have_v = self._reference(self._ok, t_s)
        pl1 = self._ok[-1][2]
        margin = pl + pl1
        if have_v and dt12 > 0:
            margin += (pl1 + self._ok[-2][2]) * dt / dt12  # the velocity estimate's own error
        return float(angle_between(R, R_pred)), self._bound(dt, dt12, have_v) + margin

    def _continuity_settles(self, hist: list, R, t_s, period_deg: float) -> bool:
        """Whether continuity from ``hist`` settles the identity of R: every copy of R under the
        grid's symmetry (``period_deg`` apart) other than R itself is beyond what the rated
        motion allows from the prediction -- the grid's own aliasing (the wagon-wheel effect)
        is excluded."""
        R_pred, dt, dt12, have_v = self._reference(hist, t_s)
        d0 = float(angle_between(R, R_pred))
        return self._bound(dt, dt12, have_v) + d0 < math.radians(period_deg)

    def _cell_deg(self) -> float:
        g = self.rig.grid
        return min(g.d_alpha_deg, g.d_beta_deg)

    def _identity_of(self, cand: _Candidate, codes: str, t_s, continuous: bool) -> tuple[bool, str, str]:
        """(identity known, why not, what settled it); ``continuous``: this step keeps a settled
        identity (:meth:`_continuity_settles` from the followed poses)."""
        sym = identify.spin_symmetry_deg(self.rig.grid)
        if cand.source == "init":
            return True, "", "init"
        if codes == "confirm" and sym >= 360.0:
            return True, "", "codes"
        if cand.source == "track":
            if not self._identity:
                return False, self._why or "identity not settled", ""
            if continuous:
                return True, "", self._identity
            dt = max(t_s - self._follow[-1][0], 0.0)
            return (
                False,
                (
                    f"the rated speed and acceleration allow a one-cell jump in {dt * 1e3:.1f} ms: "
                    f"continuity cannot settle the grid's identity"
                    + ("" if self.rig.grid.coding.kind != "none" else " (a plain grid has no codes)")
                ),
                "",
            )
        # acquired
        if cand.ambiguity_deg == 0.0:
            return True, "", "codes"
        if cand.snapped:
            return True, "", "continuity"
        return False, cand.ambiguity_why or "identity not settled", ""

    # ------------------------------------------------------------------ state
    def _commit(self, cand: _Candidate, est: PoseEstimate, t_s: float, frames: dict) -> PoseEstimate:
        """Update the tracker's state from the judged estimate (an ok one refined, when asked,
        once it has passed the element check) and return it."""
        if cand.solved:
            self._init = None  # a start is used for the first frame that could be solved
        if est.status == "ok":
            jump = self._element_jump(est) if cand.source == "track" else ""
            if jump:
                self._reset()
                return dataclasses.replace(
                    est,
                    status="lost",
                    reason=jump,
                    R_stator_from_rotor=None,
                    protection_deg=float("nan"),
                    identity="",
                )
            est = self._refined(est, frames)
            # an ok acquisition passed the motion check against the history, so it continues it
            self._start_w = self._init_w if cand.source == "init" else None
            self._ok = (self._ok + [(t_s, est.R_stator_from_rotor, math.radians(est.protection_deg))])[-2:]
            self._follow = (self._follow + [(t_s, est.R_stator_from_rotor)])[-2:]
            self._identity = est.identity
            self._codes = cand.codes_acc
            self._ambiguity, self._why = 0.0, ""
            self._amb_run = 0
            self._elements = dict(est.elements)
        elif est.status == "ambiguous":
            self._amb_run = self._amb_run + 1 if cand.source == "track" else 1
            if cand.source != "track":
                self._follow = []
            self._follow = (self._follow + [(t_s, est.R_stator_from_rotor)])[-2:]
            self._identity = ""
            self._codes = cand.codes_acc
            self._ambiguity = est.spin_ambiguity_deg
            self._why = est.reason
            self._elements = dict(est.elements)
        elif cand.solved and cand.source in ("track", "init") and judge.rig_limited(est.reason):
            # lost to the rig file's uncertainty alone, the image evidence held: the pose is
            # followed, so that the prediction keeps up with the rotor (an uncalibrated rig's
            # frames are all lost, for a reason that says to calibrate, not for a drifting search)
            self._follow = (self._follow + [(t_s, cand.est.R_stator_from_rotor)])[-2:]
        # otherwise rejected: keep predicting from the last followed poses (the search radius
        # grows with the time since)
        ev = est.evidence
        if est.status == "ok":
            self._motion_faults = 0
        elif ev is not None and ev.motion_deg > ev.motion_allowed_deg:
            self._motion_faults += 1
            if self._motion_faults >= 2:
                # one such frame may be a corrupted image; two running mean the rotor really moves
                # beyond the ratings, on which continuity rests: the identity is no longer settled
                self._ok, self._identity = [], ""
                self._ambiguity = self._cell_deg()
                self._why = (
                    "the motion exceeded the rig's rated speed and acceleration in two frames running: "
                    "continuity no longer settles the grid's identity"
                )
        return est

    def _snap_to_continuity(self, cand: _Candidate, t_s: float) -> None:
        """An acquisition known only up to the grid's spin symmetry (or d_beta, codes unread):
        if the rated motion since the last ok frame cannot reach a symmetric copy, take the copy
        nearest the pose that frame predicts, relabel the lines, and mark it settled."""
        rig = self.rig
        if cand.ambiguity_why.startswith("another alpha"):
            return
        n_b = rig.grid.n_beta_lines
        step_lines = max(1, int(round(cand.ambiguity_deg / rig.grid.d_beta_deg)))
        R_pred = self._reference(self._ok, t_s)[0]
        R0 = cand.est.R_stator_from_rotor
        db = np.deg2rad(rig.grid.d_beta_deg)
        shifts = range(0, n_b, step_lines)
        m = min(
            shifts, key=lambda m: float(angle_between_rotations(R0 @ matrix_from_rotvec([m * db, 0.0, 0.0]), R_pred))
        )
        if m:
            S = matrix_from_rotvec([m * db, 0.0, 0.0])
            R = R0 @ S
            # line j under R0 is line j - m under R
            lines = {}
            for name, (cam, lp) in cand.lines.items():
                idx = np.where(lp.family == extract.BETA, (lp.index - m) % n_b, lp.index)
                edge = np.where(lp.family == extract.ALPHA, (lp.edge - m) % n_b, lp.edge)
                lines[name] = (cam, dataclasses.replace(lp, index=idx, edge=edge))
            cand.lines = lines
            cand.obs = observations(lines, rig)
            if cand.fit is not None:
                cand.fit = dataclasses.replace(cand.fit, R_stator_from_rotor=cand.fit.R_stator_from_rotor @ S)
            cand.est = dataclasses.replace(
                cand.est,
                R_stator_from_rotor=R,
                elements={k: element_of_centre(rig, self.cameras[k], R) for k in cand.est.elements},
            )
        cand.snapped = self._continuity_settles(
            self._ok, cand.est.R_stator_from_rotor, t_s, min(cand.ambiguity_deg, self._cell_deg())
        )

    def _reset(self):
        self._follow, self._ok, self._elements = [], [], {}
        self._identity, self._codes = "", None

    def _element_jump(self, est: PoseEstimate) -> str:
        """Patent FIG. 2F: between frames the centre stays in its element or enters one of the
        eight neighbours; anything else means lock was lost."""
        n_b = self._n_beta
        for name, (k, j) in est.elements.items():
            if name in self._elements:
                k0, j0 = self._elements[name]
                dj = min((j - j0) % n_b, (j0 - j) % n_b)
                if abs(k - k0) > 1 or dj > 1:
                    return (
                        f"{name}: optical centre jumped from element ({k0},{j0}) to ({k},{j}), "
                        f"beyond the eight neighbours"
                    )
        return ""
