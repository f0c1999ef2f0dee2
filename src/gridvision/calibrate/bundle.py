"""Calibration of a real rig from a hand-turned recording: every sensor's intrinsics, lens
distortion and mounting pose, together with every frame's rotor pose, by bundle adjustment over
the grid's centre-line points.

The recording is any sequence of frame sets in which a person turns the ball (poses unknown).
Two stages, repeated:

1. **Associate** (:func:`associate`): frame by frame, the grid's edges are measured where the
   current rig model and the pose predicted from the last frames put them
   (:func:`gridvision.encoder.extract.measure_lines`, all sensors, full frames), and the frame's pose
   is fitted to them (:func:`gridvision.encoder.solvers.fit_rotation`).  Each point keeps the line it
   was measured on.  The first frame's pose is ``home`` when given, else acquired from the
   image (:func:`gridvision.encoder.identify.acquire`; on a plain grid it may be a symmetric copy of
   the truth, which changes nothing here: the grid looks the same from it).
2. **Adjust** (:func:`adjust`): all parameters at once by Levenberg-Marquardt on the normal
   equations, the frames' poses eliminated frame by frame (Schur complement), Huber weights
   re-computed every iteration, the Jacobian by grouped forward differences (a point depends
   only on its sensor's parameters and its frame's pose).  Residuals: each point's distance
   from its line on the sphere, in pixels (the tracker's residual,
   :func:`gridvision.encoder.solvers.normal_equations`, through the candidate camera: undistort,
   ray, sphere, rotor frame); weak priors at the nominal rig
   (:data:`PRIOR_SIGMA`), so a parameter the recording cannot see stays nominal instead of
   wandering.  At most ``max_frames`` evenly spaced frames, thinned to ``points_per_frame``
   points per sensor and frame -- except the home frame, which keeps all its points (below).

Last, the rig's defocus blur, which centroids do not need but the profile line estimator does,
is estimated from the line profiles of a few frames (:mod:`gridvision.calibrate.defocus`) and
written to the calibrated rig's ``[blur]``.

Gauge: images cannot tell a turn of the whole stator frame (every camera and every pose
turned together).  With ``home`` the first frame's pose fixes it (the stator frame is the
one in which the ball started at ``home``): that one frame's line points alone decide the
turn, so its measurement error -- noise and the pixel-phase bias of the line centres, which
adds up at the rest pose, where the lines lie along the pixel axes -- becomes a constant error
of every pose recovered with the calibrated rig; without, the mean of the sensors' mounting
rotations (in the stator frame) is held at zero: the calibrated stator frame is then the
nominal one up to the constant rotation of the true mean mounting error, which the report
states.  Grid print offsets: a rotation of the print about the shaft is the rotor frame's
definition and is not observable; no other print parameter is estimated.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..core.conventions import exp_so3, rotor_alpha_beta_from_direction
from ..encoder import extract, solvers
from ..encoder.judge import Thresholds
from ..rig.camera import Camera, CameraModel
from ..rig.optics import cell_px, line_width_px
from ..rig.spec import Rig
from .defocus import DefocusEstimate, estimate_defocus
from .gauge import home_turn, turned_stator

__all__ = [
    "PARAMETERS",
    "PRIOR_SIGMA",
    "UNITS",
    "Association",
    "Calibration",
    "associate",
    "adjust",
    "calibrate",
    "calibrated_rig",
    "observability_advice",
    "observability_warnings",
    "thin",
    "subset_frames",
]

# per-sensor parameters, in the order of the parameter vector
PARAMETERS = (
    "rot_x",
    "rot_y",
    "rot_z",
    "off_x",
    "off_y",
    "off_z",
    "fx",
    "fy",
    "cx",
    "cy",
    "k1",
    "k2",
    "p1",
    "p2",
    "k3",
)
#: the unit of each parameter (rotations deg, offsets mm, focal lengths and principal point px)
UNITS = {
    "rot_x": "deg",
    "rot_y": "deg",
    "rot_z": "deg",
    "off_x": "mm",
    "off_y": "mm",
    "off_z": "mm",
    "fx": "px",
    "fy": "px",
    "cx": "px",
    "cy": "px",
    "k1": "",
    "k2": "",
    "p1": "",
    "p2": "",
    "k3": "",
}
#: 1-sigma of the priors at the nominal rig, in each parameter's unit (fx, fy: relative): what a
#: workshop's tolerances allow.  Wide enough that a recording that sees a parameter decides it.
PRIOR_SIGMA = {
    "rot_x": 3.0,
    "rot_y": 3.0,
    "rot_z": 3.0,
    "off_x": 1.0,
    "off_y": 1.0,
    "off_z": 2.0,
    "fx": 0.05,
    "fy": 0.05,
    "cx": 10.0,
    "cy": 10.0,
    "k1": 0.5,
    "k2": 0.5,
    "p1": 0.02,
    "p2": 0.02,
    "k3": 1.0,
}
_NOISE_PX = 0.1  # data residuals are divided by this (px) so that priors and data share units


@dataclass(frozen=True)
class Association:
    """Line points of a recording with the line each belongs to, and each frame's pose.

    Per point (n,): ``frame`` (index into ``R_stator_from_rotor``), ``sensor`` (index into the
    rig's sensors), ``uv_px`` (n, 2) in the distorted image, ``family`` (0 alpha, 1 beta),
    ``index`` (line index), ``mm_per_px``.  Per frame (m,): ``R_stator_from_rotor`` (m, 3, 3),
    ``frame_ids`` (the recording's frame numbers), ``residual_px`` (RMS of the frame's fit).
    """

    frame: np.ndarray
    sensor: np.ndarray
    uv_px: np.ndarray
    family: np.ndarray
    index: np.ndarray
    mm_per_px: np.ndarray
    R_stator_from_rotor: np.ndarray
    frame_ids: np.ndarray
    residual_px: np.ndarray
    skipped: tuple = ()

    def __len__(self) -> int:
        return len(self.frame)


@dataclass(frozen=True)
class Calibration:
    """Result of :func:`calibrate`.

    ``rig``: the calibrated rig (a normal rig, :func:`gridvision.rig.rig_to_toml` writes it);
    ``params`` / ``sigma``: sensor -> {parameter: value / 1-sigma} in the units of
    :data:`PARAMETERS` (rotations deg, offsets mm, focal lengths and principal point px);
    ``nominal``: the same for the nominal rig; ``prior_share``: sensor -> {parameter: posterior
    sigma over prior sigma} (near 1: the recording does not see it); ``residual_px``: RMS
    before (nominal rig) and after; ``gauge``: how the stator frame was fixed;
    ``R_stator_from_rotor``: the recording's poses (m, 3, 3) in the calibrated stator frame;
    ``defocus``: the blur estimate written to the rig's ``[blur] defocus_sigma_px``
    (:class:`gridvision.calibrate.defocus.DefocusEstimate`; None when not estimated).
    """

    rig: Rig
    params: dict
    sigma: dict
    nominal: dict
    prior_share: dict
    residual_px: dict
    gauge: str
    R_stator_from_rotor: np.ndarray
    frame_ids: np.ndarray
    association: Association
    residuals_before: np.ndarray
    residuals_after: np.ndarray
    warnings: list = field(default_factory=list)
    first_association: Association | None = None  # the nominal rig's (for residuals_before)
    defocus: DefocusEstimate | None = None  # the estimate written to the rig's [blur]


# --------------------------------------------------------------------------- parameters <-> rig


def _sensor_params(cam: Camera) -> np.ndarray:
    s = cam.spec
    d = np.zeros(5)
    d[: len(cam.dist_coeffs)] = cam.dist_coeffs
    return np.array([*s.mount_rotation_deg, *s.mount_offset_mm, cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, *d])


def _with_params(spec, x: np.ndarray):
    n_dist = 5 if spec.lens == "pinhole" else 4
    return dataclasses.replace(
        spec,
        mount_rotation_deg=tuple(float(v) for v in x[0:3]),
        mount_offset_mm=tuple(float(v) for v in x[3:6]),
        focal_px=(float(x[6]), float(x[7])),
        principal_point_px=(float(x[8]), float(x[9])),
        distortion=tuple(float(v) for v in x[10 : 10 + n_dist]),
    )


def calibrated_rig(rig: Rig, sensor_params: dict) -> Rig:
    """``rig`` with each named sensor's mounting, intrinsics and distortion replaced by a
    parameter vector in the order and units of :data:`PARAMETERS`."""
    sensors = tuple(
        _with_params(s, np.asarray(sensor_params[s.name], float)) if s.name in sensor_params else s for s in rig.sensors
    )
    return dataclasses.replace(rig, sensors=sensors)


def _line_residuals_px(p_rotor_unit: np.ndarray, family, index, mm_per_px, grid, radius_mm) -> np.ndarray:
    """The tracker's residual (solvers.normal_equations): alpha-line points R1 (alpha - k da),
    beta-line points R1 sin(alpha) wrap(beta - j db), over mm_per_px."""
    a, b = rotor_alpha_beta_from_direction(p_rotor_unit)
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    r_a = a - index * da
    r_b = np.sin(a) * ((b - index * db + np.pi) % (2 * np.pi) - np.pi)
    return np.where(family == 0, r_a, r_b) * radius_mm / mm_per_px


# --------------------------------------------------------------------------- associate


def associate(
    rig: Rig,
    frames,
    home: np.ndarray | None = None,
    poses: np.ndarray | None = None,
    search_px: float | None = None,
    thresholds: Thresholds | None = None,
    progress=None,
) -> Association:
    """Measure every frame's line points with ``rig`` and fit the frame's pose (see the module
    docstring).  ``frames``: iterable of :class:`gridvision.io.Frame`; ``home``: the
    first frame's pose R_stator_from_rotor (3, 3), else acquired; ``poses`` (m, 3, 3): use these
    as each frame's prediction (a second pass after :func:`adjust`) instead of extrapolating;
    ``search_px``: how far from its predicted place a line is looked for (default 0.3 cell)."""
    from ..encoder.identify import acquire
    from ..encoder.tracking import extrapolate_pose, observations

    th = thresholds or Thresholds()
    cams = {c.name: c for c in rig.cameras}
    names = [c.name for c in rig.cameras]
    cols = {k: [] for k in ("frame", "sensor", "uv", "family", "index", "mmpp")}
    Rs, ids, res, skipped, hist = [], [], [], [], []
    for i, fr in enumerate(frames):
        if progress is not None:
            progress(i)
        imgs = {n: v for n, v in fr.images.items() if n in cams}
        if not imgs:
            if home is not None and not hist and poses is None:
                raise ValueError(
                    f"the first frame (frame {fr.index}), whose pose --home gives, has no usable image: "
                    + ("; ".join(fr.problems) or "no image")
                )
            skipped.append((fr.index, "; ".join(fr.problems) or "no image"))
            continue
        if poses is not None:
            R_pred = poses[len(Rs)] if len(Rs) < len(poses) else poses[-1]
        elif not hist:
            if home is not None:
                R_pred = np.asarray(home, float)
            else:
                acq = acquire(rig, cams, imgs, th)
                if acq.R_stator_from_rotor is None:
                    skipped.append((fr.index, f"acquisition: {acq.reason}"))
                    continue
                R_pred = acq.R_stator_from_rotor
        else:
            R_pred = extrapolate_pose(hist, fr.t_s)
        R = R_pred
        lines = {}
        for width in (search_px,) if search_px is not None else (None, 2.0):
            lines = {}
            for n, (img, win) in imgs.items():
                cam = cams[n]
                srch = width if width is not None else 0.3 * cell_px(rig, cam)
                f = extract.normalise_image(img, cam.spec.bit_depth)
                lines[n] = (
                    cam,
                    extract.measure_lines(
                        f,
                        win,
                        cam,
                        R,
                        rig.grid,
                        rig.radius_mm,
                        srch,
                        line_width_px(rig, cam),
                        th.min_contrast,
                        th.faint_fraction,
                    ),
                )
            obs = observations(lines, rig)
            if len(obs) < 12:
                break
            fit = solvers.fit_rotation(R, obs, rig.grid, rig.radius_mm, huber_px=0.5, outlier_px=5.0)
            R = fit.R_stator_from_rotor
        obs = observations(lines, rig)
        if len(obs) < 12:
            if home is not None and not hist and poses is None:
                # the home pose is the first frame's: a later frame must not be held at it
                raise ValueError(
                    f"the first frame (frame {fr.index}), whose pose --home gives, could not be measured: "
                    f"only {len(obs)} line points at the home pose (is it the home frame, and the home pose right?)"
                )
            skipped.append((fr.index, f"only {len(obs)} line points"))
            continue
        fit = solvers.fit_rotation(R, obs, rig.grid, rig.radius_mm, huber_px=0.5, outlier_px=5.0)
        R = fit.R_stator_from_rotor
        k = len(Rs)
        for s_pos, (n, (_cam, lp)) in enumerate(lines.items()):
            keep = fit.inlier[obs.sensor == s_pos]
            cols["frame"].append(np.full(int(keep.sum()), k))
            cols["sensor"].append(np.full(int(keep.sum()), names.index(n)))
            cols["uv"].append(lp.uv_px[keep])
            cols["family"].append(lp.family[keep])
            cols["index"].append(lp.index[keep])
            cols["mmpp"].append(lp.mm_per_px[keep])
        Rs.append(R)
        ids.append(fr.index)
        res.append(fit.residual_px)
        hist.append((fr.t_s, R))
        hist = hist[-3:]
    if not Rs:
        raise ValueError(
            "no frame of the recording could be measured: "
            + ("; ".join(f"frame {f}: {why}" for f, why in skipped[:3]) or "no frames")
        )
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    return Association(
        cat["frame"].astype(int),
        cat["sensor"].astype(int),
        cat["uv"].reshape(-1, 2),
        cat["family"].astype(int),
        cat["index"].astype(int),
        cat["mmpp"],
        np.array(Rs),
        np.array(ids),
        np.array(res),
        tuple(skipped),
    )


# --------------------------------------------------------------------------- adjust


def _free_mask(rig: Rig, fix: tuple[str, ...]) -> np.ndarray:
    """(n_sensors, 15) bool: the parameters adjusted (fisheye lenses have no k3 slot)."""
    mask = np.ones((len(rig.sensors), len(PARAMETERS)), bool)
    for s, spec in enumerate(rig.sensors):
        if spec.lens == "fisheye":
            mask[s, 14] = False
        for name in fix:
            mask[s, PARAMETERS.index(name)] = False
    return mask


def thin(assoc: Association, per_sensor_frame: int = 48, seed: int = 0, whole: tuple[int, ...] = ()) -> Association:
    """At most ``per_sensor_frame`` points of each sensor in each frame (a fixed random choice):
    neighbouring points on a line carry nearly the same information, and the adjustment's cost
    grows with the points.  The frames ``whole`` keep all their points."""
    rng = np.random.default_rng(seed)
    key = assoc.frame * 64 + assoc.sensor
    order = rng.permutation(len(assoc))
    k_sorted = key[order]
    srt = np.argsort(k_sorted, kind="stable")
    k2 = k_sorted[srt]
    first = np.r_[0, np.flatnonzero(np.diff(k2)) + 1]
    rank = np.arange(len(k2)) - np.repeat(first, np.diff(np.r_[first, len(k2)]))
    keep = order[srt][rank < per_sensor_frame]
    keep = np.sort(np.union1d(keep, np.flatnonzero(np.isin(assoc.frame, whole))))
    return dataclasses.replace(
        assoc,
        frame=assoc.frame[keep],
        sensor=assoc.sensor[keep],
        uv_px=assoc.uv_px[keep],
        family=assoc.family[keep],
        index=assoc.index[keep],
        mm_per_px=assoc.mm_per_px[keep],
    )


def adjust(
    rig: Rig,
    assoc: Association,
    home: np.ndarray | None = None,
    fix: tuple[str, ...] = ("k3",),
    iterations: int = 40,
    huber_px: float = 0.3,
    verbose: int = 0,
    with_covariance: bool = False,
):
    """Bundle adjustment of every sensor's parameters and every frame's pose (module docstring).

    Levenberg-Marquardt on the normal equations with the poses eliminated frame by frame (the
    Schur complement: the camera block is solved, then each frame's 3x3 block), Huber weights
    (``huber_px``) re-computed every iteration.  The Jacobian is by grouped forward differences:
    a point depends only on its sensor's parameters and its frame's pose, so one evaluation
    perturbs parameter i of every sensor and one perturbs pose component k of every frame.
    With ``home`` the first frame's pose is held at it (the gauge); without, the sensors' mean
    mounting rotation (stator frame) is held at zero by three stiff prior rows.

    Returns (sensor_params dict name -> (15,) in :data:`PARAMETERS` units, poses (m, 3, 3),
    sigma dict name -> (15,) 1-sigma, prior_share dict name -> (15,) posterior over prior sigma,
    residuals_px (n,) after, iterations run); with ``with_covariance`` a seventh element: the
    posterior covariance of the adjusted parameters, ``(names SENSOR.PARAM, (n_c, n_c) array)``
    in :data:`PARAMETERS` units (the gauge rows included: it does not hold the gauge's freedom).
    """
    unknown = [f for f in fix if f not in PARAMETERS]
    if unknown:
        raise ValueError(f"cannot fix {unknown[0]!r}: parameters are {', '.join(PARAMETERS)}")
    cams = rig.cameras
    n_s, n_f, n_p = len(cams), len(assoc.R_stator_from_rotor), len(PARAMETERS)
    mask = _free_mask(rig, fix)
    free = np.flatnonzero(mask.ravel())
    n_c = len(free)
    x_nom = np.stack([_sensor_params(c) for c in cams])
    sig_prior = _prior_sigma(x_nom, free)
    R_base = assoc.R_stator_from_rotor.copy()
    if home is not None:
        R_base[0] = np.asarray(home, float)
    frame_free = np.ones(n_f, bool)
    if home is not None:
        frame_free[0] = False
    G = _gauge_rows(cams, free, home)

    def camera_x(c):
        x = x_nom.copy().ravel()
        x[free] = c
        return x.reshape(n_s, n_p)

    def residuals(c, Rf):
        return _point_residuals(rig, assoc, camera_x(c), Rf)

    steps = _difference_steps(x_nom, free)

    def jacobian(c, Rf, r0):
        return _grouped_jacobian(residuals, assoc, free, steps, c, Rf, r0)

    def cost(r, c):
        return _huber_cost(r, c, x_nom.ravel()[free], sig_prior, G, huber_px)

    c = x_nom.ravel()[free].copy()
    Rf = R_base
    r = residuals(c, Rf)
    f_now = cost(r, c)
    lam = 1e-3
    it = 0
    A = np.eye(n_c)
    for it in range(1, iterations + 1):
        Jc, Jp = jacobian(c, Rf, r)
        wgt = np.where(np.abs(r) <= huber_px, 1.0, huber_px / np.maximum(np.abs(r), 1e-12)) / _NOISE_PX**2
        # normal equations, poses eliminated per frame
        A, gc, D, B, gp = _normal_blocks(Jc, Jp, r, wgt, assoc.frame, n_f)
        A = A + np.diag(1.0 / sig_prior**2) + G.T @ G
        gc = gc + (c - x_nom.ravel()[free]) / sig_prior**2 + G.T @ (G @ c)
        improved = False
        for _ in range(10):
            dc, dp = _damped_step(A, gc, D, B, gp, lam, frame_free)
            c_new, R_new = c + dc, _turned(Rf, dp)
            r_new = residuals(c_new, R_new)
            f_new = cost(r_new, c_new) if np.all(np.isfinite(r_new)) else np.inf
            if f_new < f_now:
                improved = True
                rel = (f_now - f_new) / max(f_now, 1e-300)
                c, Rf, r, f_now = c_new, R_new, r_new, f_new
                lam = max(lam / 10.0, 1e-9)
                break
            lam *= 10.0
        if verbose:
            print(f"adjust: iteration {it}: cost {f_now:.6g}, RMS {np.sqrt(np.mean(r * r)):.4f} px, lambda {lam:.1e}")
        if not improved or rel < 1e-10:
            break
    S_inv, sd, scale = _camera_posterior(*jacobian(c, Rf, r), r, assoc.frame, frame_free, sig_prior, G)
    return _adjust_result(cams, free, camera_x(c), Rf, r, it, sd, sig_prior, scale, S_inv if with_covariance else None)


def _adjust_result(cams, free, x, Rf, r, it, sd, sig_prior, scale, S_inv):
    """:func:`adjust`'s return tuple (per-sensor dicts by name; the covariance last unless ``S_inv`` is None)."""
    n_s, n_p = len(cams), len(PARAMETERS)
    sigma = np.zeros(n_s * n_p)
    share = np.full(n_s * n_p, np.nan)
    sigma[free] = sd * scale
    share[free] = sd / sig_prior
    names = [cam.name for cam in cams]
    out = (
        {n: x[s] for s, n in enumerate(names)},
        Rf,
        {n: sigma.reshape(n_s, n_p)[s] for s, n in enumerate(names)},
        {n: share.reshape(n_s, n_p)[s] for s, n in enumerate(names)},
        r,
        it,
    )
    if S_inv is not None:
        labels = tuple(f"{names[j // n_p]}.{PARAMETERS[j % n_p]}" for j in free)
        out = out + ((labels, S_inv * scale**2),)
    return out


def _prior_sigma(x_nom: np.ndarray, free: np.ndarray) -> np.ndarray:
    """The prior 1-sigma of each free camera column (:data:`PRIOR_SIGMA`; fx, fy relative to nominal)."""
    return np.array(
        [
            [PRIOR_SIGMA[p] * (x_nom[s, i] if p in ("fx", "fy") else 1.0) for i, p in enumerate(PARAMETERS)]
            for s in range(len(x_nom))
        ]
    ).ravel()[free]


def _gauge_rows(cams, free: np.ndarray, home) -> np.ndarray:
    """(3, n_c) stiff rows holding the sensors' mean mounting rotation at zero (all zero with ``home``)."""
    n_s, n_p = len(cams), len(PARAMETERS)
    # gauge rows without home: (1/n) sum_s R_nom_s rot_s (deg) = 0, stiff (1e-4 deg)
    G = np.zeros((3, len(free)))
    if home is None:
        for s, c in enumerate(cams):
            for i in range(3):
                col = np.flatnonzero(free == s * n_p + i)
                if len(col):
                    G[:, col[0]] = c.R_stator_from_nominal_cam[:, i] / n_s / 1e-4
    return G


def _turned(Rf: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Every frame's pose Rf[f] turned by exp(w[f]) on the rotor side."""
    return np.einsum("fij,fjk->fik", Rf, np.array([exp_so3(v) for v in w]))


def _difference_steps(x_nom: np.ndarray, free: np.ndarray) -> np.ndarray:
    """The forward-difference step of each free camera column (rotations 1e-5 deg)."""
    n_p = len(PARAMETERS)
    steps = np.maximum(1e-6 * np.abs(x_nom.ravel()[free]), 1e-7)
    is_rot = np.isin(free % n_p, [0, 1, 2])
    steps[is_rot] = 1e-5
    return steps


def _grouped_jacobian(residuals, assoc: Association, free: np.ndarray, steps: np.ndarray, c, Rf, r0):
    """(Jc (n, n_c), Jp (n, 3)) of ``residuals(c, Rf)`` by grouped forward differences (:func:`adjust`)."""
    n_c, n_p, n_f = len(free), len(PARAMETERS), len(assoc.R_stator_from_rotor)
    owner = free // n_p  # sensor of each free camera column
    h_pose = 1e-7
    Jc = np.zeros((len(assoc), n_c))
    for i in range(n_p):
        cols = np.flatnonzero(free % n_p == i)
        if not len(cols):
            continue
        cp = c.copy()
        cp[cols] += steps[cols]
        dr = residuals(cp, Rf) - r0
        for col in cols:
            sel = assoc.sensor == owner[col]
            Jc[sel, col] = dr[sel] / steps[col]
    Jp = np.zeros((len(assoc), 3))
    for k in range(3):
        w = np.zeros((n_f, 3))
        w[:, k] = h_pose
        Jp[:, k] = (residuals(c, _turned(Rf, w)) - r0) / h_pose
    return Jc, Jp


def _huber_cost(r, c, c_nom, sig_prior, G, huber_px: float) -> float:
    """The adjustment's objective: Huber data cost over _NOISE_PX squared, plus the prior and gauge terms."""
    a = np.abs(r)
    hub = np.where(a <= huber_px, 0.5 * r * r, huber_px * (a - 0.5 * huber_px))
    prior = (c - c_nom) / sig_prior
    return float(hub.sum() / _NOISE_PX**2 + 0.5 * prior @ prior + 0.5 * np.sum((G @ c) ** 2))


def _damped_step(A, gc, D, B, gp, lam: float, frame_free: np.ndarray):
    """One Levenberg-Marquardt step (dc (n_c,), dp (n_f, 3)) at damping ``lam``, poses eliminated per frame."""
    Dl = D + lam * (D * np.eye(3)) + 1e-12 * np.eye(3)
    Dl[~frame_free] = np.eye(3)
    Bf = np.where(frame_free[:, None, None], B, 0.0)
    gpf = np.where(frame_free[:, None], gp, 0.0)
    Dinv = np.linalg.inv(Dl)
    BD = np.einsum("fcj,fjk->fck", Bf, Dinv)
    S = A + lam * np.diag(np.diag(A)) - np.einsum("fck,fdk->cd", BD, Bf)
    rhs = -gc + np.einsum("fck,fk->c", BD, gpf)
    dc = np.linalg.solve(S, rhs)
    dp = -np.einsum("fjk,fk->fj", Dinv, gpf + np.einsum("fck,c->fk", Bf, dc))
    return dc, dp


def _camera_posterior(Jc, Jp, r, frame: np.ndarray, frame_free: np.ndarray, sig_prior, G):
    """(S_inv, 1-sigma, scale) of the camera block: Schur complement inverse, robust data scatter / _NOISE_PX."""
    # marginal covariance of the camera block: the Schur complement's inverse, scaled by the
    # data's own scatter (robust) over the assumed _NOISE_PX
    n_c = len(sig_prior)
    A_data, _, D, B, _ = _normal_blocks(Jc, Jp, r, np.full(len(r), 1.0 / _NOISE_PX**2), frame, len(frame_free))
    D[~frame_free] = np.eye(3)
    B[~frame_free] = 0.0
    BD = np.einsum("fcj,fjk->fck", B, np.linalg.inv(D + 1e-12 * np.eye(3)))
    S = A_data - np.einsum("fck,fdk->cd", BD, B) + np.diag(1.0 / sig_prior**2) + G.T @ G
    scale = max(1.4826 * np.median(np.abs(r)) / _NOISE_PX, 1e-3)
    try:
        S_inv = np.linalg.inv(S)
        sd = np.sqrt(np.clip(np.diag(S_inv), 0, None))
    except np.linalg.LinAlgError:
        S_inv = np.full((n_c, n_c), np.inf)
        sd = np.full(n_c, np.inf)
    return S_inv, sd, scale


# --------------------------------------------------------------------------- whole run


def observability_advice(parameter: str) -> str:
    """What motion (or measurement) would make a parameter observable from a recording."""
    if parameter.startswith("rot") or parameter in ("cx", "cy"):
        return (
            "the principal point and the mounting tilt shift the image alike; turn the ball over the whole "
            "cone (shaft inclined in every direction) so that lines sweep the entire field"
        )
    if parameter in ("off_z", "fx", "fy"):
        return (
            "focal length and distance along the axis trade off in a small field; tilt the shaft across the "
            "whole cone so the view's curvature changes, or measure the working distance and fix off_z"
        )
    if parameter in ("off_x", "off_y"):
        return "a sideways shift shows only through the sphere's curvature; turn the ball to the edges of the cone"
    return "turn the ball so that grid lines pass through the image corners, where distortion is largest"


def observability_warnings(
    rig: Rig, prior_share: dict, fix: tuple[str, ...] = ("k3",), limit: float = 0.5
) -> list[str]:
    """One warning per adjusted parameter whose posterior sigma is more than ``limit`` of its
    prior's (the recording hardly sees it), with the motion that would fix it."""
    out = []
    mask = _free_mask(rig, fix)
    for s, cam in enumerate(rig.cameras):
        for i, pname in enumerate(PARAMETERS):
            share = prior_share[cam.name][i]
            if mask[s, i] and share > limit:
                out.append(
                    f"{cam.name}.{pname} is not observable from this recording (its uncertainty is "
                    f"{100 * share:.0f} % of the prior's: it stays near nominal); {observability_advice(pname)}"
                )
    return out


def subset_frames(assoc: Association, max_frames: int) -> Association:
    """The association restricted to at most ``max_frames`` evenly spaced frames, the first always
    among them (it carries the home pose), renumbered."""
    m = len(assoc.R_stator_from_rotor)
    if m <= max_frames:
        return assoc
    pick = np.unique(np.round(np.linspace(0, m - 1, max_frames)).astype(int))
    new_index = -np.ones(m, int)
    new_index[pick] = np.arange(len(pick))
    keep = new_index[assoc.frame] >= 0
    return dataclasses.replace(
        assoc,
        frame=new_index[assoc.frame[keep]],
        sensor=assoc.sensor[keep],
        uv_px=assoc.uv_px[keep],
        family=assoc.family[keep],
        index=assoc.index[keep],
        mm_per_px=assoc.mm_per_px[keep],
        R_stator_from_rotor=assoc.R_stator_from_rotor[pick],
        frame_ids=assoc.frame_ids[pick],
        residual_px=assoc.residual_px[pick],
    )


def calibrate(
    rig: Rig,
    frames_factory,
    home: np.ndarray | None = None,
    fix: tuple[str, ...] = ("k3",),
    passes: int = 2,
    max_frames: int = 120,
    points_per_frame: int = 48,
    progress_factory=None,
    verbose: int = 0,
    defocus_frames: int = 4,
    refine_home: bool = True,
) -> Calibration:
    """Calibrate ``rig`` (nominal) from a recording (module docstring).

    ``frames_factory()``: a new iterable of the recording's :class:`gridvision.io.Frame`
    on each call (each pass reads the recording again).  ``home``: the first frame's pose
    (3, 3) when known (fixes the stator frame), else the mean-mounting gauge.  ``fix``:
    parameter names held at their nominal values (default k3).  ``passes``: associate-adjust
    rounds, each associating with the rig the last one made.  The adjustment uses at most
    ``max_frames`` evenly spaced frames and ``points_per_frame`` points per sensor and frame
    (with ``home``, the first frame keeps all its points: it alone fixes the stator frame);
    a last association with the calibrated rig gives every frame's pose and the residuals after.
    ``defocus_frames``: frames (evenly spaced) whose line profiles estimate the rig's defocus
    blur (:func:`gridvision.calibrate.defocus.estimate_defocus`), written to the calibrated
    rig's ``[blur]`` (0: keep the nominal rig's).  ``refine_home`` (with ``home``): the stator
    frame is then set by the home frame's photometric refinement with the calibrated rig
    (:mod:`gridvision.calibrate.gauge`), not by its line points alone.
    ``progress_factory(stage)``: a callable taking the frame count done (optional).
    """

    if passes < 1:
        raise ValueError(f"passes = {passes!r}: calibration needs at least one associate-adjust pass")

    def assoc_with(r, stage):
        return associate(r, frames_factory(), home=home, progress=progress_factory(stage) if progress_factory else None)

    assoc0 = assoc = assoc_with(rig, "associate (nominal rig)")
    before = _residuals_for(rig, assoc0)
    cur, sigma, share = rig, {}, {}
    post = ((), np.zeros((0, 0)))
    params = {c.name: _sensor_params(c) for c in rig.cameras}
    # with home the first frame's pose is held: its points alone decide the turn of the whole
    # stator frame, which every pose recovered with the calibrated rig carries, so all of them
    # are used (thinned to 48 per sensor, benchmarks/calibration.py's stator frame came out
    # 0.00044 deg off, 0.00023 deg with all: docs/guide/calibrating.md)
    whole = (0,) if home is not None else ()
    for p in range(passes):
        if p > 0:
            assoc = assoc_with(cur, f"associate (pass {p + 1})")
        params, _, sigma, share, _, _, post = adjust(
            rig,
            thin(subset_frames(assoc, max_frames), points_per_frame, whole=whole),
            home=home,
            fix=fix,
            verbose=verbose,
            with_covariance=True,
        )
        cur = calibrated_rig(rig, params)
    # the posterior, and what the gauge leaves unknown, become the calibrated rig's [uncertainty]
    from ..rig.uncertainty import posterior_uncertainty

    unc, gauge_deg = posterior_uncertainty(rig, post[0], post[1], home is not None)
    cur = dataclasses.replace(cur, uncertainty=unc)
    final = assoc_with(cur, "associate (calibrated rig)")
    after = _residuals_for(cur, final)
    blur = None
    if defocus_frames > 0:
        m = len(final.frame_ids)
        pick = np.unique(np.round(np.linspace(0, m - 1, min(defocus_frames, m))).astype(int))
        blur = estimate_defocus(
            cur, frames_factory(), {int(final.frame_ids[i]): final.R_stator_from_rotor[i] for i in pick}
        )
        if blur is not None:
            cur = dataclasses.replace(cur, blur=dataclasses.replace(cur.blur, defocus_sigma_px=round(blur.sigma_px, 3)))
    gauge_note = ""
    if home is not None and refine_home:
        # the stator frame from the home frame's best estimate, not from its line points alone
        first = next((fr for fr in frames_factory() if fr.images), None)
        C, gauge_note = (None, "no home frame") if first is None else home_turn(cur, first.images, home)
        if C is not None:
            cur = turned_stator(cur, C)
            params = {c.name: _sensor_params(c) for c in cur.cameras}
            final = dataclasses.replace(final, R_stator_from_rotor=C @ final.R_stator_from_rotor)
    names = [c.name for c in rig.cameras]
    x_nom = {c.name: _sensor_params(c) for c in rig.cameras}
    warnings = observability_warnings(rig, share, fix)
    gauge = (
        "home: the stator frame is the one in which the first frame's pose is the given home pose"
        + (f" ({gauge_note})" if gauge_note else "")
        if home is not None
        else "mean mounting: the stator frame is the nominal one turned so that the sensors' mean mounting rotation "
        "is zero; it differs from the true stator frame by the true mean mounting rotation, which images cannot "
        f"show (1-sigma {gauge_deg:.3g} deg per axis from the nominal rig's tolerances, written as [uncertainty] "
        "stator_rotation_deg; give --home to fix it by a known first pose)"
    )
    return Calibration(
        cur,
        {n: dict(zip(PARAMETERS, params[n])) for n in names},
        {n: dict(zip(PARAMETERS, sigma[n])) for n in names},
        {n: dict(zip(PARAMETERS, x_nom[n])) for n in names},
        {n: dict(zip(PARAMETERS, share[n])) for n in names},
        {"before": float(np.sqrt(np.mean(before**2))), "after": float(np.sqrt(np.mean(after**2)))},
        gauge,
        final.R_stator_from_rotor,
        final.frame_ids,
        final,
        before,
        after,
        warnings,
        assoc0,
        blur,
    )


def _residuals_for(rig: Rig, assoc: Association) -> np.ndarray:
    """Residuals (px) of an association's points under ``rig`` at the association's poses."""
    x = np.stack([_sensor_params(c) for c in rig.cameras])
    return _point_residuals(rig, assoc, x, assoc.R_stator_from_rotor)


def _point_residuals(rig: Rig, assoc: Association, x: np.ndarray, R_frames: np.ndarray) -> np.ndarray:
    """Residuals (px, (n,)) of every point through the cameras of parameter vectors ``x``
    ``(n_sensors, 15)`` (:data:`PARAMETERS`) at the frames' poses ``R_frames`` ``(m, 3, 3)``."""
    r = np.zeros(len(assoc))
    for s, cam in enumerate(rig.cameras):
        sel = assoc.sensor == s
        if not sel.any():
            continue
        p = CameraModel(cam, x[s]).sphere_points(assoc.uv_px[sel], rig.radius_mm) / rig.radius_mm
        p_rot = np.einsum("nji,nj->ni", R_frames[assoc.frame[sel]], p)
        r[sel] = _line_residuals_px(
            p_rot, assoc.family[sel], assoc.index[sel], assoc.mm_per_px[sel], rig.grid, rig.radius_mm
        )
    return r


def _normal_blocks(Jc: np.ndarray, Jp: np.ndarray, r: np.ndarray, wgt: np.ndarray, frame: np.ndarray, n_f: int):
    """The weighted normal equations of the adjustment in blocks: camera block A = Jc^T W Jc and
    gradient Jc^T W r; per frame the pose block D_f (3, 3), the coupling B_f (n_c, 3) and the pose
    gradient (3,) -- the pieces the Schur complement eliminates the poses with."""
    WJc, WJp = Jc * wgt[:, None], Jp * wgt[:, None]
    D = np.zeros((n_f, 3, 3))
    np.add.at(D, frame, WJp[:, :, None] * Jp[:, None, :])
    B = np.zeros((n_f, Jc.shape[1], 3))
    np.add.at(B, frame, WJc[:, :, None] * Jp[:, None, :])
    gp = np.zeros((n_f, 3))
    np.add.at(gp, frame, WJp * r[:, None])
    return WJc.T @ Jc, WJc.T @ r, D, B, gp
