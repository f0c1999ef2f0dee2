"""Orientation recovery from frames: windowed extraction, identification, solvers, tracking.

The library API under ``gridvision recover``.  A :class:`Tracker` holds the state of one image
sequence (the last estimates) and turns each frame set into a :class:`PoseEstimate`:

1. per sensor, a readout window around the nodes predicted near the optical centre from the
   last estimate (the full frame when there is none), :func:`choose_window`;
2. centre-line points measured near their predicted places within the search radius r_m
   derived from the rig's rated speed (:func:`search_radius_px`), identified by the prediction
   (the patent's grid-element tracking, generalised to every edge in view);
3. the least-squares rotation over all points of all sensors (or the patent's closed forms);
4. a second, narrow measurement pass around the refined pose, and the final fit;
5. a status: ``ok``, ``ambiguous`` (a plain grid seen without a start: the spin is known only
   up to a multiple of d_beta), ``lost`` (too few points, residual too large, or the optical
   centre jumped further than into one of the eight neighbouring grid elements) or
   ``bad-image``.

Without a prior (the first frame with ``init="absolute"``, or after a loss) the pose is
acquired from detected junctions by :mod:`gridvision.identify`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import extract, identify, solvers
from .conventions import angle_between_rotations, rotor_alpha_beta_from_direction
from .rig import Camera, Rig, Window

__all__ = ["RecoverConfig", "PoseEstimate", "Tracker", "search_radius_px", "choose_window",
           "observations", "STATUSES"]

STATUSES = ("ok", "ambiguous", "lost", "bad-image")

#: tracking trusts a line's identity only if it is found within this fraction of a cell of its
#: predicted place (the search radius is capped a little above, at 0.4 cell)
IDENTITY_LIMIT_CELLS = 0.33


@dataclass(frozen=True)
class RecoverConfig:
    """Recovery settings (defaults suit the presets).

    window: "quarter" reads half the rows and half the columns around the predicted element
    (the patent's partial readout), "full" the whole frame.  solver: "lsq" or "patent".
    """

    window: str = "quarter"
    solver: str = "lsq"
    frame_dt_s: float | None = None     # frame interval for r_m; None: from the timestamps
    min_points: int = 12
    max_residual_px: float = 0.6
    patent_tolerance_deg: float = 0.05
    velocity_prediction: bool = True

    def __post_init__(self):
        if self.window not in ("quarter", "full"):
            raise ValueError(f"window must be 'quarter' or 'full', got {self.window!r}")
        if self.solver not in ("lsq", "patent"):
            raise ValueError(f"solver must be 'lsq' or 'patent', got {self.solver!r}")


@dataclass(frozen=True)
class PoseEstimate:
    """One frame's result.  ``R_stator_from_rotor`` is None unless status is ok or ambiguous."""

    status: str
    reason: str = ""
    R_stator_from_rotor: np.ndarray | None = None
    residual_px: float = float("nan")
    std_deg: tuple[float, float, float] = (float("nan"),) * 3
    points: dict = field(default_factory=dict)      # sensor -> line points used
    nodes: dict = field(default_factory=dict)       # sensor -> nodes found
    windows: dict = field(default_factory=dict)     # sensor -> Window read
    elements: dict = field(default_factory=dict)    # sensor -> (k, j) element of the optical centre
    spin_ambiguity_deg: float = 0.0                 # > 0: spin known modulo this
    solver: str = "lsq"
    R_track: np.ndarray | None = None               # the least-squares fit that tracking follows


# --------------------------------------------------------------------------- helpers


def line_width_px(rig: Rig, camera: Camera) -> float:
    """The grid line's width in pixels at the optical centre (H direction, the finer pitch)."""
    mm_per_px = (camera.spec.working_distance_mm / camera.fx_px)
    return rig.grid.line_width_mm / mm_per_px


def cell_px(rig: Rig, camera: Camera) -> float:
    """Smallest grid cell side in pixels near the optical centre (beta cells shrink as sin a)."""
    mm_per_px = camera.spec.working_distance_mm / min(camera.fx_px, camera.fy_px)
    cell_mm = rig.radius_mm * np.deg2rad(min(rig.grid.d_alpha_deg, rig.grid.d_beta_deg))
    return cell_mm / mm_per_px


def search_radius_px(rig: Rig, camera: Camera, frame_dt_s: float) -> tuple[float, bool]:
    """The patent's r_m: how far a line can move in one frame at the rated speed, plus a
    1.5 px margin, capped at 0.4 cell (beyond that neighbouring lines are confused).

    Returns (r_m, within_limit); within_limit is False when the rated speed needs more than the
    cap at this frame interval, i.e. tracking can lose lock.
    """
    px_per_mm = max(camera.fx_px, camera.fy_px) / camera.spec.working_distance_mm
    move = np.deg2rad(rig.rated_speed_deg_s) * frame_dt_s * rig.radius_mm * px_per_mm
    cap = 0.4 * cell_px(rig, camera)
    r = move + 1.5
    return float(min(r, cap)), bool(r <= cap)


def choose_window(rig: Rig, camera: Camera, R: np.ndarray | None, policy: str,
                  available: Window) -> Window:
    """Rows n..m, columns j..k to read: centred on the grid element that holds the optical
    centre under the predicted pose (quarter policy), or the whole available area."""
    if policy == "full" or R is None:
        return available
    g = rig.grid
    a, b = rotor_alpha_beta_from_direction(camera.q_stator @ R)
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    # the element's centre, projected
    ac, bc = (np.floor(a / da) + 0.5) * da, (np.floor(b / db) + 0.5) * db
    sa = np.sin(ac)
    p = R @ np.array([np.cos(ac), sa * np.cos(bc), sa * np.sin(bc)]) * rig.radius_mm
    uv, _ = camera.project(p)
    cu, cv = np.clip(uv, [0, 0], [camera.width_px - 1, camera.height_px - 1])
    h, w = camera.height_px // 2, camera.width_px // 2
    r0 = int(np.clip(round(cv - h / 2), available.row0, max(available.row0, available.row1 - h + 1)))
    c0 = int(np.clip(round(cu - w / 2), available.col0, max(available.col0, available.col1 - w + 1)))
    return Window(r0, min(r0 + h - 1, available.row1), c0, min(c0 + w - 1, available.col1))


def observations(lines: dict, rig: Rig) -> solvers.LineObservations:
    """Stack line points of all sensors (sphere directions, px scales) for the fit."""
    lps = [lp for _, lp in lines.values()]
    if not lps or sum(len(lp) for lp in lps) == 0:
        z = np.zeros(0)
        return solvers.LineObservations(np.zeros((0, 3)), z.astype(int), z.astype(int), z, z.astype(int))
    return solvers.LineObservations(
        np.concatenate([lp.d_stator for lp in lps]), np.concatenate([lp.family for lp in lps]),
        np.concatenate([lp.index for lp in lps]), np.concatenate([lp.mm_per_px for lp in lps]),
        np.concatenate([np.full(len(lp), s) for s, lp in enumerate(lps)]))


def element_of_centre(rig: Rig, camera: Camera, R: np.ndarray) -> tuple[int, int]:
    """Grid element (k, j) holding the optical centre: alpha in [k, k+1) d_alpha, beta in
    [j, j+1) d_beta (patent FIG. 2C-2D)."""
    a, b = rotor_alpha_beta_from_direction(camera.q_stator @ R)
    return (int(np.floor(a / np.deg2rad(rig.grid.d_alpha_deg))),
            int(np.floor(b / np.deg2rad(rig.grid.d_beta_deg))))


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
        frame absolutely.
    """

    def __init__(self, rig: Rig, config: RecoverConfig | None = None, init_R: np.ndarray | None = None):
        self.rig = rig
        self.config = config or RecoverConfig()
        self.cameras = {c.name: c for c in rig.cameras}
        self._prev: list[tuple[float, np.ndarray]] = []   # (t, R) of recent ok frames
        self._init = None if init_R is None else np.asarray(init_R, float)
        self._ambiguous = False
        self._elements: dict = {}
        self._second_pass = False

    # -- prediction
    def _predict(self, t_s: float) -> np.ndarray | None:
        if self._init is not None:
            return self._init
        if not self._prev:
            return None
        t1, R1 = self._prev[-1]
        if self.config.velocity_prediction and len(self._prev) >= 2:
            t0, R0 = self._prev[-2]
            if t1 > t0:
                # constant angular velocity: extrapolate the last step's rotation (log/exp on
                # SO(3); the step is small, far from the log's singularity at 180 deg)
                D = R1 @ R0.T
                ang = float(angle_between_rotations(R0, R1))
                axis = np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
                nrm = np.linalg.norm(axis)
                if nrm < 1e-15:
                    return R1
                w = axis / nrm * ang / (t1 - t0)
                return solvers._rodrigues(w * (t_s - t1)) @ R1
        return R1

    def _dt(self, t_s: float) -> float:
        if self.config.frame_dt_s is not None:
            return self.config.frame_dt_s
        if self._prev:
            return max(t_s - self._prev[-1][0], 1e-6)
        return 1.0 / 30.0

    def step(self, frames: dict, t_s: float = 0.0) -> PoseEstimate:
        """Recover one frame set.

        ``frames``: sensor name -> (image array as read, Window that the image covers).  A
        sensor may be missing (its frame was bad); recovery then uses the others.
        """
        prior = self._predict(t_s)
        ambiguity = 0.0
        reason = ""
        if prior is None:
            acq = identify.acquire(self.rig, self.cameras, frames, self.config)
            if acq.R_stator_from_rotor is None:
                return PoseEstimate("lost", acq.reason, solver=self.config.solver)
            ambiguity = acq.spin_ambiguity_deg
            reason = acq.reason
            search = {n: 0.4 * cell_px(self.rig, c) for n, c in self.cameras.items()}
            self._second_pass = True
            # refine the best hypothesis and its close rivals (other alpha indices); the fit
            # residual decides, and a near tie stays ambiguous
            tries = [self._refine(frames, R, search) for R in (acq.R_stator_from_rotor, *acq.alternatives)]
            tries.sort(key=lambda e: (e.status != "ok", e.residual_px))
            est = tries[0]
            if len(tries) > 1 and est.status == "ok":
                others = [e for e in tries[1:] if e.status == "ok"]
                if others and others[0].residual_px < 1.2 * est.residual_px + 0.02:
                    ambiguity = max(ambiguity, self.rig.grid.d_beta_deg)
                    reason = (f"another alpha index fits nearly as well (residual "
                              f"{others[0].residual_px:.3f} vs {est.residual_px:.3f} px)")
                elif others and reason.startswith("another alpha index"):
                    reason = ""
                    if ambiguity > 0:
                        reason = f"plain grid acquired without a start: spin known modulo {ambiguity:g} deg"
        else:
            self._second_pass = False
            search = {n: search_radius_px(self.rig, c, self._dt(t_s))[0] for n, c in self.cameras.items()}
            est = self._refine(frames, prior, search)
        if est.status == "ok":
            self._init = None
            jump = self._element_jump(est)
            if jump:
                est = PoseEstimate("lost", jump, solver=est.solver, windows=est.windows,
                                   residual_px=est.residual_px, points=est.points, nodes=est.nodes)
                self._prev.clear()
                self._elements.clear()
                return est
            if ambiguity > 0 or self._ambiguous:
                self._ambiguous = True
                est = _replace(est, status="ambiguous", spin_ambiguity_deg=ambiguity or est.spin_ambiguity_deg
                               or self.rig.grid.d_beta_deg,
                               reason=reason or "plain grid acquired without a start: spin known "
                                                 f"modulo {self.rig.grid.d_beta_deg:g} deg")
            self._prev = (self._prev + [(t_s, est.R_stator_from_rotor)])[-2:]
            self._elements = dict(est.elements)
        elif est.R_track is not None:
            # the reported solver failed but the image fit holds: keep tracking on it
            self._init = None
            self._prev = (self._prev + [(t_s, est.R_track)])[-2:]
            self._elements = dict(est.elements)
        else:
            self._prev.clear()
            self._elements.clear()
        return est

    def _element_jump(self, est: PoseEstimate) -> str:
        """Patent FIG. 2F: between frames the centre stays in its element or enters one of the
        eight neighbours; anything else means lock was lost."""
        n_b = self.rig.grid.n_beta_lines
        for name, (k, j) in est.elements.items():
            if name in self._elements:
                k0, j0 = self._elements[name]
                dj = min((j - j0) % n_b, (j0 - j) % n_b)
                if abs(k - k0) > 1 or dj > 1:
                    return (f"{name}: optical centre jumped from element ({k0},{j0}) to ({k},{j}), "
                            f"beyond the eight neighbours")
        return ""

    def _measure(self, frames, R, search, windows=None):
        lines = {}
        used = {}
        for name, cam in self.cameras.items():
            if name not in frames:
                continue
            img, avail = frames[name]
            w = windows[name] if windows else choose_window(self.rig, cam, R, self.config.window, avail)
            sub = img[w.row0 - avail.row0:w.row1 - avail.row0 + 1, w.col0 - avail.col0:w.col1 - avail.col0 + 1]
            f = extract.normalise_image(sub, cam.spec.bit_depth)
            lines[name] = (cam, extract.measure_lines(f, w, cam, R, self.rig.grid, self.rig.radius_mm,
                                                      search[name], line_width_px(self.rig, cam)))
            used[name] = w
        return lines, used

    def _refine(self, frames, prior, search) -> PoseEstimate:
        cfg = self.config
        lines, used = self._measure(frames, prior, search)
        obs = observations(lines, self.rig)
        if len(obs) < cfg.min_points:
            return PoseEstimate("lost", f"only {len(obs)} line points found near their predicted "
                                f"places", windows=used, solver=cfg.solver)
        fit = solvers.fit_rotation(prior, obs, self.rig.grid, self.rig.radius_mm)
        R_meas = prior    # the pose the sites were predicted from (node offsets refer to it)
        # a second, narrow pass centred on the refined pose when the prediction was far off
        # (the centroid window follows the ink, so a close prediction needs no second look)
        # how far the lines moved from their predicted places (robust: 90th percentile over
        # the inliers, so a stray point does not count)
        moved = np.abs(fit.residuals_px - fit.initial_residuals_px)[fit.inlier]
        moved_px = float(np.percentile(moved, 90)) if len(moved) else float("inf")
        if not self._second_pass:
            # tracking: a line found far from its predicted place may be its neighbour (the
            # grid is periodic); beyond a third of a cell the identities are not certain
            limit = IDENTITY_LIMIT_CELLS * min(cell_px(self.rig, self.cameras[n]) for n in lines)
            if moved_px > limit:
                return PoseEstimate("lost", f"lines moved {moved_px:.1f} px from their predicted places, more "
                                    f"than {IDENTITY_LIMIT_CELLS:g} of a grid cell ({limit:.1f} px): their "
                                    f"identity is not certain", windows=used, solver=cfg.solver,
                                    residual_px=fit.residual_px)
        if moved_px > 1.0 or self._second_pass or cfg.solver == "patent":
            narrow = {n: 1.0 for n in search}
            R_meas = fit.R_stator_from_rotor
            lines, used = self._measure(frames, R_meas, narrow, used)
            obs = observations(lines, self.rig)
            if len(obs) < cfg.min_points:
                return PoseEstimate("lost", f"only {len(obs)} line points on the second pass",
                                    windows=used, solver=cfg.solver)
            fit = solvers.fit_rotation(fit.R_stator_from_rotor, obs, self.rig.grid, self.rig.radius_mm)
        if cfg.solver == "patent":
            nodes = {n: extract.nodes_from_lines(lp, cam, R_meas, self.rig.grid,
                                                 self.rig.radius_mm) for n, (cam, lp) in lines.items()}
            node_counts = {n: len(v) for n, v in nodes.items()}
        else:
            node_counts = {n: extract.count_nodes(lp, self.rig.grid.n_beta_lines)
                           for n, (cam, lp) in lines.items()}
        R = fit.R_stator_from_rotor
        solver = cfg.solver
        if cfg.solver == "patent":
            Rp, why = identify.patent_solve(self.rig, self.cameras, nodes, R, lines)
            if Rp is None:
                good_fit = fit.residual_px <= cfg.max_residual_px
                return PoseEstimate("lost", f"patent solver: {why}", windows=used, solver=solver,
                                    nodes=node_counts, R_track=R if good_fit else None,
                                    elements={n: element_of_centre(self.rig, self.cameras[n], R)
                                              for n in lines})
            R = Rp
        std = tuple(float(np.rad2deg(np.sqrt(max(v, 0.0)))) for v in np.diag(fit.cov_stator_rad2))
        status, reason = "ok", ""
        n_in = int(fit.inlier.sum())
        residual = fit.residual_px
        disagree = 0.0
        if solver == "patent":
            # the closed forms use a few nodes; judge them by all the line points they must
            # explain, and by the least-squares fit of those points (a rotation about an
            # optical axis moves a small window's points little but is an error all the same)
            r = _prior_residuals(R, obs, self.rig)[fit.inlier]
            residual = float(np.sqrt(np.mean(r**2))) if len(r) else float("inf")
            disagree = float(np.rad2deg(angle_between_rotations(R, fit.R_stator_from_rotor)))
            sigma = float(np.rad2deg(np.sqrt(max(np.trace(fit.cov_stator_rad2), 0.0))))
            limit = max(cfg.patent_tolerance_deg, 6.0 * sigma)
        if residual > cfg.max_residual_px:
            status, reason = "lost", (f"residual {residual:.2f} px exceeds {cfg.max_residual_px:g} px"
                                      + (" (the closed form disagrees with the image)"
                                         if solver == "patent" else ""))
        elif solver == "patent" and disagree > limit:
            status, reason = "lost", (f"the closed form disagrees with the least-squares fit by "
                                      f"{disagree:.3f} deg (limit {limit:.3f})")
        elif n_in < cfg.min_points:
            status, reason = "lost", f"only {n_in} inlier line points"
        elements = {n: element_of_centre(self.rig, self.cameras[n], fit.R_stator_from_rotor) for n in lines}
        track_ok = fit.residual_px <= cfg.max_residual_px and n_in >= cfg.min_points
        return PoseEstimate(status, reason, R if status == "ok" else None, residual, std,
                            points={n: int((fit.inlier & (obs.sensor == s)).sum())
                                    for s, n in enumerate(lines)},
                            nodes=node_counts, windows=used,
                            elements=elements, solver=solver,
                            R_track=fit.R_stator_from_rotor if track_ok else None)


def _prior_residuals(R, obs, rig) -> np.ndarray:
    return solvers.residuals_px(R, obs, rig.grid, rig.radius_mm)


def _replace(est: PoseEstimate, **kw) -> PoseEstimate:
    import dataclasses

    return dataclasses.replace(est, **kw)
