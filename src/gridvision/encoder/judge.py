"""The judge stage of recovery: is an estimate ``ok``, and how wrong can it be?

An absolute encoder that says ``ok`` while it is wrong is worse than none.  Following the
integrity concept of trusted positioning systems (GNSS RAIM: design notes sec. 7), each
estimate is tested against evidence that does not come from the fit alone, and each ``ok``
carries a *protection level*: a bound on its total rotation error.

Evidence (each a pure function here; :class:`gridvision.encoder.tracking.Tracker` gathers it):

* **residuals against the noise the image shows** (:func:`local_scatter_px`): the scatter of
  the centre-line points about a straight line fitted along each grid edge (5 sites per edge)
  is measurement noise whatever the pose; the global fit's RMS residual must not exceed it by
  more than :attr:`Thresholds.residual_ratio` (a shifted, rotated or mirrored image, a wrong
  rig or an occluder shows up as residuals that are smooth along each edge but do not fit the
  grid's geometry);
* **each sensor's own fit agrees with the joint fit** (:func:`sensor_disagreement_rad`): one
  Gauss-Newton step from the joint pose over that sensor's points alone; the step must stay
  within the two fits' protection levels (two sensors are two independent paths, as in a
  functional-safety encoder; swapped sensors or one corrupted frame fail it);
* **line codes** on coded grids, read on every frame and accumulated over a tracked run
  (:func:`gridvision.encoder.identify.code_evidence`, judged by :func:`code_verdict`);
* **motion** since the last ``ok`` within the rig's rated speed and acceleration
  (:func:`motion_allowance_rad`); the same allowance decides whether continuity can settle the
  grid's identity: when the allowed motion plus the measured deviation from the prediction
  could reach a copy one cell (or one spin period) away, a jump to it (the grid's own
  aliasing, the wagon-wheel effect) would look smooth, and only codes can tell;
* **the protection level** against an alert limit (:attr:`Thresholds.alert_limit_deg`): an
  estimate too uncertain to use is not ``ok`` however well it fits.

The protection level (:func:`protection_rad`) is ``k sigma_max + b sqrt(n lambda_max)``: the
covariance of the fit (``sigma_max`` its largest 1-sigma axis) plus the largest pose error a
systematic bias of ``b`` px in every point could cause (for least squares with Jacobian J the
error from a bias vector of norm ``b sqrt(n)`` is at most ``b sqrt(n) / sigma_min(J)``).
``gridvision bench --suite integrity`` measures that it holds.

All angles here are radians; :class:`Thresholds` documents every constant with its reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core import kernels as _k

__all__ = [
    "Thresholds",
    "Evidence",
    "RIG_LIMITED",
    "rig_limited",
    "local_scatter_px",
    "edge_scatter_px",
    "protection_rad",
    "sensor_disagreement_rad",
    "sensor_evidence_rad",
    "code_verdict",
    "motion_allowance_rad",
    "verdict",
    "ambiguous_evidence_fault",
]


@dataclass(frozen=True)
class Thresholds:
    """Every threshold of recovery -- the judge, and the identification and tracking stages before
    it -- with its reason (angles in deg, lengths in px; ``RecoverConfig.thresholds``)."""

    #: the fit's RMS residual may exceed the local scatter by this factor: the local line fit
    #: absorbs the lines' own curvature over one edge (2 of 5 sites' degrees of freedom), and the
    #: centroid's pose-dependent bias near crossings adds a little.  Measured on Table 2 XYz
    #: (patent-dual, 2 DN, 0.7 px blur): median 1.1, largest 2.1
    residual_ratio: float = 3.0
    #: residuals below this are never judged too large: on noise-free renders the scatter is
    #: tiny and the renderer's and centroid's own bias (~0.03 px) dominates (measured residuals
    #: up to 0.036 px, 7 x the scatter)
    residual_floor_px: float = 0.06
    #: k of the protection level: multiples of the fit's largest 1-sigma axis
    protection_k: float = 5.0
    #: b of the protection level: systematic error of a centre-line point that the residuals
    #: cannot show (anti-aliasing, blur asymmetry, node accuracy 0.03 px measured; 2x margin)
    bias_px: float = 0.06
    #: line-code evidence: an alternative identity must be this much worse (chi-square units,
    #: about 5 sigma) for the codes to confirm, this much better for them to contradict
    code_margin_chi2: float = 25.0
    #: code chi-square per line above which the codes do not match the print at all (wrong rig,
    #: occluded lines): then they neither confirm nor contradict
    code_fit_per_line: float = 9.0
    #: the motion since the last ok frame may exceed the rated speed by this factor (timestamp
    #: jitter, the rated figure being nominal)
    speed_margin: float = 1.25
    #: a sensor needs this many inlier points for its own fit to count as evidence
    min_sensor_points: int = 12
    #: residuals above this are never ok, whatever the scatter (a frame of noise shows a large
    #: scatter too): centre-line points of a fitting grid are a fraction of a pixel off
    max_residual_px: float = 0.6
    #: alert limit (deg): an estimate whose protection level exceeds it is not usable (RAIM: a fix
    #: is usable only while its protection level is below the alert limit).  Clean frames of
    #: the presets give 0.02 deg (two sensors) to 0.25 deg (one sensor, whose roll about its
    #: optical axis rests on a small window); swapped sensors or a wrong rig give 0.8-1.7 deg
    alert_limit_deg: float = 0.5

    # -- identification and tracking (the stages before the judge)
    #: tracking trusts a line's identity only if it is found within this fraction of a cell of
    #: its predicted place (the search radius r_m is capped a little above, at 0.4 cell)
    identity_limit_cells: float = 0.33
    #: lines that moved more than this (px, 90th percentile) from their prediction are measured
    #: again in a narrow pass around the first estimate
    second_pass_px: float = 1.0
    #: the narrow pass's search half-length (px): the first estimate is within a pixel
    narrow_search_px: float = 1.0
    #: a line point farther than this (px) from the estimate's line is an outlier (dust,
    #: highlights); the least-squares fit uses the same figure
    outlier_px: float = 2.5
    #: acquisition: a rival alpha index whose refined fit's residual is within this factor
    #: (plus ``acquire_rival_px``) of the best one is not excluded, and the frame is ambiguous
    acquire_rival_factor: float = 1.2
    acquire_rival_px: float = 0.02
    #: acquisition's search half-length, as a fraction of a cell (the prediction is a junction
    #: fit, a fraction of a cell off)
    acquire_search_cells: float = 0.4
    #: the patent's search radius r_m: the rated motion in one frame plus this margin (px) ...
    search_margin_px: float = 1.5
    #: ... capped at this fraction of a cell (beyond, neighbouring lines are confused)
    search_cap_cells: float = 0.4
    #: a line site counts only if its ink is at least this deep (fraction of the background) ...
    min_contrast: float = 0.15
    #: ... and at least this fraction of the median depth (dust, shadow and occluders are fainter)
    faint_fraction: float = 0.35
    #: least squares: residuals beyond this (px) are Huber-weighted down
    huber_px: float = 0.5
    #: acquisition: a junction counts as on a grid node within this fraction of a cell (the
    #: skeleton's junctions are about a pixel off, a cell is tens of pixels)
    acquire_node_cells: float = 0.3
    #: acquisition: the junction next to the centre's must lie within this many cells of it
    acquire_neighbour_cells: float = 2.0
    #: acquisition: hypotheses are kept while their shaft lies within the rig's feasible cone
    #: plus this margin (deg), so that a pose at the cone's edge is not lost to noise
    acquire_cone_margin_deg: float = 10.0
    #: acquisition: another alpha index whose junction score (RMS surface distance) is within
    #: this factor (plus this fraction of the node tolerance) of the best makes the frame
    #: ambiguous; rivals within the looser pair are refined on the line points to decide
    acquire_score_factor: float = 1.5
    acquire_score_slack: float = 0.02
    acquire_refine_factor: float = 2.0
    acquire_refine_slack: float = 0.05
    #: an ambiguous frame promises its pose modulo a named symmetry set, so it needs the evidence
    #: an ok frame has: at least this many grid nodes (line crossings) in all, which pin the
    #: pose across both line families (29 line points and no node left a frame 60 deg off)
    ambiguous_min_nodes: int = 4
    #: combing (gridvision.encoder.combing): a frame's even-row and odd-row fits may lie this
    #: fraction of the sum of their protection levels apart.  Their bias terms are common to both
    #: fields (the same lines, the same blur) and cancel in the difference, their noise terms
    #: add in quadrature (0.71 of the sum).  Measured on progressive frames (0-12 DN, 0-1.5 px
    #: defocus, 0-8 ms motion blur at 30-120 deg/s, 420 frames): at most 0.22 of the sum, so 0.5
    #: keeps a 2x margin; with 1.0, combed frames at 2.6 deg/s (0.033 deg between the fields)
    #: stayed ok at up to 0.98 of their protection level, with 0.5 from 2 deg/s on none is ok
    combing_fraction: float = 0.5


@dataclass(frozen=True)
class Evidence:
    """What the judge saw of one estimate (for the reason text and the output columns)."""

    residual_px: float = float("nan")
    scatter_px: float = float("nan")
    sensor_deg: tuple = ()  # ((name, disagreement deg, allowed deg), ...)
    codes: str = "n/a"  # confirm | contradict | inconclusive | n/a
    motion_deg: float = float("nan")  # angle since the last ok frame
    motion_allowed_deg: float = float("nan")
    identity: str = ""  # init | codes | continuity | acquired | ""
    continuous: bool = False  # this step alone would keep a settled identity
    rig_deg: float = 0.0  # the rig term of the protection level (gridvision.encoder.protection)


# --------------------------------------------------------------------------- evidence


def local_scatter_px(
    residuals_px: np.ndarray, group: np.ndarray, frac: np.ndarray, inlier: np.ndarray, min_sites: int = 4
) -> tuple[float, float, int]:
    """Noise the image shows, and the fit's residual over the same points.

    Per grid edge with at least ``min_sites`` inlier sites a straight line is fitted to the
    residuals along the edge; what is left is measurement noise whatever the pose.  Sites whose
    leftover is far beyond the others (4 robust sigma: dust, a highlight) are set aside, and
    both figures are taken over the rest.

    Parameters
    ----------
    residuals_px : (n,) float
        Signed residuals of the points under the fitted pose.
    group : (n,) int
        Edge key of each point (sensor, family, line index, edge index).
    frac : (n,) float
        Site position along the edge (cells).
    inlier : (n,) bool
    min_sites : int
        Edges with fewer inlier sites are skipped (a line through 3 points leaves 1 dof).

    Returns
    -------
    (scatter_px, residual_px, dof) : float, float, int
        ``scatter = sqrt(sum leftover^2 / dof)``, dof = sum over edges of (sites - 2), and the
        RMS of the fit's residuals over the same sites; NaN, NaN, 0 when no edge qualifies.
    """
    sc, res, dof = _k.local_scatter(
        np.ascontiguousarray(residuals_px, float),
        np.ascontiguousarray(group, np.int64),
        np.ascontiguousarray(frac, float),
        np.ascontiguousarray(inlier, np.bool_),
        int(min_sites),
    )
    return float(sc), float(res), int(dof)


def edge_scatter_px(
    residuals_px: np.ndarray,
    sensor: np.ndarray,
    family: np.ndarray,
    index: np.ndarray,
    edge: np.ndarray,
    frac: np.ndarray,
    inlier: np.ndarray,
    min_sites: int = 4,
) -> tuple[float, float, int]:
    """:func:`local_scatter_px` of line points grouped by the grid edge they lie on: sensor
    index, family, line index and edge index (the other line's index) of each point, as
    :class:`gridvision.encoder.solvers.LineObservations` holds them; one compiled call."""
    sc, res, dof = _k.edge_scatter(
        np.ascontiguousarray(residuals_px, float),
        np.ascontiguousarray(sensor, np.int64),
        np.ascontiguousarray(family, np.int64),
        np.ascontiguousarray(index, np.int64),
        np.ascontiguousarray(edge, np.int64),
        np.ascontiguousarray(frac, float),
        np.ascontiguousarray(inlier, np.bool_),
        int(min_sites),
    )
    return float(sc), float(res), int(dof)


def protection_rad(H: np.ndarray, residuals_px: np.ndarray, th: Thresholds, inlier: np.ndarray | None = None) -> float:
    """Bound (rad) on the total rotation error of a least-squares fit.

    Parameters
    ----------
    H : (3, 3) float
        Unweighted normal matrix J^T J (px^2 / rad^2) over the n inlier points.
    residuals_px : (n,) float
        Inlier residuals at the solution (or, with ``inlier``, all residuals).
    inlier : (m,) bool, optional
        Which of ``residuals_px`` are the inliers (default: all).

    Returns ``k s sqrt(lambda_max(H^-1)) + b sqrt(n lambda_max(H^-1))`` with s the residual
    standard deviation (n - 3 dof); inf when H is singular (compiled,
    :func:`gridvision.core.kernels.protection`).
    """
    r = np.ascontiguousarray(residuals_px, float)
    inl = np.ones(len(r), np.bool_) if inlier is None else np.ascontiguousarray(inlier, np.bool_)
    return float(_k.protection(np.ascontiguousarray(H, float), r, inl, th.protection_k, th.bias_px))


def sensor_evidence_rad(
    R: np.ndarray,
    d_stator: np.ndarray,
    family: np.ndarray,
    index: np.ndarray,
    mm_per_px: np.ndarray,
    sensor: np.ndarray,
    inlier: np.ndarray,
    n_sensors: int,
    d_alpha_rad: float,
    d_beta_rad: float,
    radius_mm: float,
    th: Thresholds,
):
    """Each sensor's own fit against the joint one, for all sensors in one pass (compiled).

    Per sensor s, over its inlier points (the line points of :class:`gridvision.encoder.solvers.LineObservations`:
    unit stator directions, family, line index, mm per px, sensor index), the unweighted normal
    equations H_s, g_s at the joint solution R (R_stator_from_rotor): the disagreement
    :func:`sensor_disagreement_rad` and the protection level :func:`protection_rad` of its points
    alone.  Returns ``(points (S,) int, disagreement_rad (S,), protection_rad (S,))``.
    """
    f = np.ascontiguousarray
    n, dis, pl = _k.sensor_checks(
        _k.as_matrix(R),
        f(d_stator, float),
        f(family, np.int64),
        f(index, np.int64),
        f(mm_per_px, float),
        f(sensor, np.int64),
        f(inlier, np.bool_),
        int(n_sensors),
        float(d_alpha_rad),
        float(d_beta_rad),
        float(radius_mm),
        th.protection_k,
        th.bias_px,
    )
    return n, dis, pl


def sensor_disagreement_rad(H_s: np.ndarray, g_s: np.ndarray) -> float:
    """Angle (rad) of one Gauss-Newton step ``-H_s^-1 g_s`` over one sensor's points from the
    joint solution: how far that sensor alone would move the pose.  inf if H_s is singular."""
    try:
        step = np.linalg.solve(H_s, g_s)
    except np.linalg.LinAlgError:
        return float("inf")
    v = float(np.linalg.norm(step))
    return v if np.isfinite(v) else float("inf")


def code_verdict(chi2_current: float, chi2_best_other: float, n_lines: int, th: Thresholds) -> str:
    """``confirm``, ``contradict`` or ``inconclusive`` from the code chi-square of the current
    identity and of the best other one (see :func:`gridvision.encoder.identify.code_evidence`)."""
    if n_lines < 3 or not np.isfinite(chi2_current):
        return "inconclusive"
    if chi2_best_other + th.code_margin_chi2 < chi2_current:
        return "contradict"
    if chi2_current > th.code_fit_per_line * n_lines:
        return "inconclusive"
    if chi2_best_other > chi2_current + th.code_margin_chi2:
        return "confirm"
    return "inconclusive"


def motion_allowance_rad(
    dt_s: float,
    rated_speed_rad_s: float,
    rated_accel_rad_s2: float,
    have_velocity: bool,
    th: Thresholds,
    dt_velocity_s: float = 0.0,
) -> float:
    """Largest deviation (rad) from the prediction that the rated motion allows after dt_s.

    With a velocity estimate (the finite difference of two earlier frames dt_velocity_s apart)
    the prediction extrapolates it, and only a change of velocity moves the pose off it: the
    acceleration's own term 0.5 a dt^2 plus the finite difference's lag 0.5 a dt_velocity dt,
    at most ``2 v dt`` (from full speed one way to full speed the other).  Without one the
    prediction is the last pose and ``v dt`` bounds the motion.  Scaled by
    :attr:`Thresholds.speed_margin`.
    """
    dt = max(float(dt_s), 0.0)
    if have_velocity:
        bound = min(0.5 * rated_accel_rad_s2 * dt * (dt + max(dt_velocity_s, 0.0)), 2.0 * rated_speed_rad_s * dt)
    else:
        bound = rated_speed_rad_s * dt
    return th.speed_margin * bound


#: in a ``lost`` reason: the image evidence held and the rig file's own stated uncertainty alone
#: put the protection level past the alert limit (the tracker follows such a frame's pose)
RIG_LIMITED = "of it from the rig file's stated uncertainty"


def rig_limited(reason: str) -> bool:
    """Whether a ``lost`` frame's reason is the rig file's uncertainty alone (:data:`RIG_LIMITED`)."""
    return RIG_LIMITED in reason


def verdict(
    *,
    residual_px: float,
    scatter_px: float,
    sensors: list,
    codes: str,
    motion_rad: float,
    motion_allowed_rad: float,
    identity_known: bool,
    identity_why: str,
    th: Thresholds,
    protection_rad_: float = 0.0,
    rig_rad_: float = 0.0,
) -> tuple[str, str]:
    """Combine the evidence into (status, reason).

    ``protection_rad_`` includes ``rig_rad_``, the rig file's own uncertainty propagated through
    the pose (:mod:`gridvision.encoder.protection`); when that share alone reaches the alert limit the
    reason says to calibrate.

    ``sensors``: (name, disagreement rad, allowed rad) per sensor with its own fit.  Order of
    the tests: the image (residuals, sensors), the codes, the motion, then the identity; the
    first that fails names the status.
    """
    limit = (
        max(th.residual_floor_px, th.residual_ratio * scatter_px) if math.isfinite(scatter_px) else th.residual_floor_px
    )
    limit = min(limit, th.max_residual_px)
    if not math.isfinite(residual_px) or residual_px > limit:
        basis = (
            f"{th.residual_ratio:g} x the {scatter_px:.3f} px scatter the image shows along each line"
            if math.isfinite(scatter_px)
            else "no grid edge had enough points to show the image's scatter"
        )
        return "lost", (
            f"residual {residual_px:.3f} px exceeds {limit:.3f} px ({basis}): the grid model does not explain the image"
        )
    for name, d, allowed in sensors:
        if not d <= allowed:
            return "lost", (
                f"{name}'s own fit is {np.rad2deg(d):.3f} deg from the joint fit (allowed "
                f"{np.rad2deg(allowed):.3f} deg): the sensors disagree"
            )
    if codes == "contradict":
        return "lost", "the line codes contradict the grid identity (another identity reads better)"
    if math.isfinite(motion_allowed_rad) and not motion_rad <= motion_allowed_rad:
        return "lost", (
            f"moved {np.rad2deg(motion_rad):.3f} deg from the motion expected since the "
            f"last ok frame, more than the rated speed and acceleration allow "
            f"({np.rad2deg(motion_allowed_rad):.3f} deg)"
        )
    if not protection_rad_ <= math.radians(th.alert_limit_deg) and rig_rad_ > 0.5 * protection_rad_:
        return "lost", (
            f"protection level {np.rad2deg(protection_rad_):.3f} deg exceeds the alert limit "
            f"{th.alert_limit_deg:g} deg, {np.rad2deg(rig_rad_):.3f} deg {RIG_LIMITED} ([uncertainty]): "
            f"calibrate the rig (gridvision calibrate --home) "
            f"or state its measured tolerances"
        )
    if not protection_rad_ <= math.radians(th.alert_limit_deg):
        return "lost", (
            f"protection level {np.rad2deg(protection_rad_):.3f} deg exceeds the alert limit "
            f"{th.alert_limit_deg:g} deg: the geometry or the noise leaves the pose too uncertain"
        )
    if not identity_known:
        return "ambiguous", identity_why
    return "ok", ""


def ambiguous_evidence_fault(
    points: dict, nodes: dict, scatter_px: float, th: Thresholds, fit_rms_px: float = 0.0
) -> str:
    """Why a frame whose identity alone is unsettled may still not be ``ambiguous`` ('' when it
    may): its residual must have been judged against the scatter the image shows (not the floor
    alone), over every inlier point too (``fit_rms_px``: the edge test sees only edges with enough
    sites, and a sensor whose image does not fit may have few), and it needs
    :attr:`Thresholds.ambiguous_min_nodes` nodes and twice the least line points of a fit
    (``min_sensor_points`` per sensor that counts)."""
    n_pts = int(sum(points.values())) if points else 0
    n_nodes = int(sum(nodes.values())) if nodes else 0
    if n_nodes < th.ambiguous_min_nodes or n_pts < 2 * th.min_sensor_points:
        return (
            f"identity not settled and too little evidence to name what the pose is right modulo: "
            f"{n_pts} line points, {n_nodes} nodes (an ambiguous frame needs {th.ambiguous_min_nodes} nodes "
            f"and {2 * th.min_sensor_points} points)"
        )
    if not math.isfinite(scatter_px):
        return (
            "identity not settled, and no grid edge had enough points to show the image's scatter: "
            "the residual is not evidence enough for an ambiguous pose"
        )
    limit = min(max(th.residual_floor_px, th.residual_ratio * scatter_px), th.max_residual_px)
    if not fit_rms_px <= limit:
        return (
            f"identity not settled, and the fit's RMS residual over all its points, {fit_rms_px:.3f} px, exceeds "
            f"{limit:.3f} px ({th.residual_ratio:g} x the {scatter_px:.3f} px scatter the image shows): the grid "
            f"model does not explain every sensor's image"
        )
    return ""
