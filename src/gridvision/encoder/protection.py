"""The rig term of the protection level: how far the rig file's own uncertainty can move a pose.

A fitted pose minimises the residuals r(w, theta) of its line points over a small rotor-frame
rotation w (``R <- R exp(w)``), with the rig's parameters theta held at the rig file's values.
When the true rig differs by d_theta, the least-squares pose moves by (implicit function
theorem at the solution, unweighted over the inliers)

    d_w = M d_theta,   M = -(J_w^T J_w)^-1 J_w^T J_theta,

so with the rig's covariance Sigma (``[uncertainty]``, :mod:`gridvision.rig.uncertainty`) the pose
error is Gaussian with covariance ``M Sigma M^T``; in the stator frame ``R M Sigma M^T R^T``, plus
the covariance of a turn of the whole stator frame (``stator_rotation_deg``: the calibration's
gauge), which moves every pose by itself.  The rig term is ``k sqrt(lambda_max)`` of that
(k = :attr:`gridvision.encoder.judge.Thresholds.protection_k`, as for the noise term): it holds for every
rig error within k sigma in every direction (Mahalanobis radius k).

theta per sensor: :data:`gridvision.rig.uncertainty.SENSOR_PARAMETERS` (mounting rotation deg and
offset mm in the nominal camera frame, fx fy cx cy px, distortion); for the rig: the sphere
radius (mm, the cameras staying where they are).  The print: every line seen is off by its own
``grid_line_mm`` across itself, independently, which moves its points' residuals by
+e / mm_per_px; their effect adds ``sigma^2 sum_L M_L M_L^T`` (M_L the pose change per mm of
line L) to the pose covariance.  J_theta and J_w are forward
differences of the residual through the camera model of :mod:`gridvision.calibrate` (the same
model as :class:`gridvision.rig.camera.Camera`), all perturbations of one sensor in one batched
evaluation.  Exact rigs cost nothing (:func:`rig_model` returns None).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.conventions import exp_so3
from ..rig import Rig
from ..rig.uncertainty import SENSOR_PARAMETERS

__all__ = ["RigModel", "rig_model", "rig_covariance"]

_N_P = len(SENSOR_PARAMETERS)
#: forward-difference steps per parameter (deg, mm, px, unitless), small against any tolerance
_STEPS = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-2, 1e-5, 1e-5, 1e-6, 1e-6, 1e-5])
_STEP_RADIUS_MM = 1e-3
_STEP_SCALE = 1e-6
_STEP_POSE_RAD = 1e-6


def _nominal_params(cam) -> np.ndarray:
    s = cam.spec
    d = np.zeros(5)
    d[: len(cam.dist_coeffs)] = cam.dist_coeffs
    return np.array([*s.mount_rotation_deg, *s.mount_offset_mm, cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, *d])


def rig_covariance(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """The rig's parameter covariance: ``(cov (n_s * 15 + 3, n_s * 15 + 3), stator (3, 3))``.

    Rows: each sensor's 15 parameters in :data:`SENSOR_PARAMETERS` order (rig order of the
    sensors), then the radius (mm).  The scalar sigmas of
    ``[uncertainty]`` give a diagonal; the rows a ``covariance`` names are replaced by it (its
    cross terms included).  ``stator``: covariance (rad^2) of a turn of the stator frame."""
    u = rig.uncertainty
    n_s = len(rig.sensors)
    n = n_s * _N_P + 1
    if u.exact:
        return np.zeros((n, n)), np.zeros((3, 3))
    sig = np.concatenate([u.sensor_sigma(c.fx_px, c.fy_px) for c in rig.cameras] + [np.array([u.radius_mm])])
    cov = np.diag(sig**2)
    if u.parameters:
        names = [c.spec.name for c in rig.cameras]
        idx = np.array(
            [
                names.index(p.rpartition(".")[0]) * _N_P + SENSOR_PARAMETERS.index(p.rpartition(".")[2])
                for p in u.parameters
            ]
        )
        cov[idx, :] = 0.0
        cov[:, idx] = 0.0
        cov[np.ix_(idx, idx)] = np.asarray(u.covariance, float)
    s2 = math.radians(u.stator_rotation_deg) ** 2
    return cov, s2 * np.eye(3)


class RigModel:
    """What the rig term needs of a rig, computed once per tracker: the covariance, which
    columns are uncertain, the cameras' nominal parameter vectors."""

    def __init__(self, rig: Rig):
        from ..rig.camera import CameraModel

        self.rig = rig
        self.cov, self.stator_cov = rig_covariance(rig)
        self.names = [c.spec.name for c in rig.cameras]
        self.cams = {c.spec.name: c for c in rig.cameras}
        self.x_nom = {c.spec.name: _nominal_params(c) for c in rig.cameras}
        var = np.diag(self.cov)
        # parameters (of any sensor) with some variance: only these are differentiated
        per = var[: len(self.names) * _N_P].reshape(len(self.names), _N_P)
        self.cam_cols = np.flatnonzero((per > 0).any(axis=0))
        self.line_var_mm2 = 0.0 if rig.uncertainty.exact else rig.uncertainty.grid_line_mm**2
        self._model = CameraModel
        # the perturbed parameter vectors are the same every frame: per sensor, evaluation 0 is
        # the nominal camera, 1..n_cam one uncertain parameter stepped each, the last the radius
        n_cam = len(self.cam_cols)
        self._pert = {}
        for name in self.names:
            cam, x0 = self.cams[name], self.x_nom[name]
            xs = np.repeat(x0[None], 1 + n_cam + 1, axis=0)
            for j, c in enumerate(self.cam_cols):
                xs[1 + j, c] += _STEPS[c]
            radius = np.full(len(xs), float(rig.radius_mm))
            radius[-1] += _STEP_RADIUS_MM
            Rn = cam.R_stator_from_nominal_cam
            Rm = np.stack([Rn @ exp_so3(np.deg2rad(v)) for v in xs[:, 0:3]])
            q = cam.center_stator_mm - Rn @ np.asarray(cam.spec.mount_offset_mm, float)
            C = q[None] + xs[:, 3:6] @ Rn.T
            plain = ~np.any(xs[:, 10:] != 0.0, axis=1)
            self._pert[name] = (xs, radius, Rm, C, (C * C).sum(1) - radius**2, plain)
        self._w_steps = [exp_so3(_STEP_POSE_RAD * e) for e in np.eye(3)]

    def _sphere_dirs(self, name: str, uv: np.ndarray) -> np.ndarray:
        """Unit stator directions (E, n, 3) of pixels ``uv`` (n, 2) through the E perturbed
        cameras of this sensor: the camera model of :class:`gridvision.calibrate.CameraModel`
        batched over E (a camera with distortion, one at a time)."""
        xs, radius, Rm, C, cc, plain = self._pert[name]
        out = np.empty((len(xs), len(uv), 3))
        if plain.any():
            P = np.flatnonzero(plain) if not plain.all() else slice(None)
            x = xs[P]
            xy0 = (uv[None, :, 0] - x[:, 8, None]) / x[:, 6, None]
            xy1 = (uv[None, :, 1] - x[:, 9, None]) / x[:, 7, None]
            Rp = Rm[P]
            d = xy0[..., None] * Rp[:, None, :, 0] + xy1[..., None] * Rp[:, None, :, 1] + Rp[:, None, :, 2]
            d /= np.sqrt((d * d).sum(axis=2, keepdims=True))
            Cp = C[P]
            bb = (d * Cp[:, None, :]).sum(axis=2)
            disc = bb * bb - cc[P][:, None]
            t = -bb - np.sqrt(np.maximum(disc, 0.0))
            out[P] = (Cp[:, None, :] + t[..., None] * d) / radius[P][:, None, None]
        for p in np.flatnonzero(~plain):
            out[p] = self._model(self.cams[name], xs[p]).sphere_points(uv, float(radius[p])) / float(radius[p])
        return out

    def term_rad(self, R: np.ndarray, lines: dict, inlier: np.ndarray, k: float) -> float:
        """The rig term (rad) of the pose ``R`` (R_stator_from_rotor) fitted to ``lines``
        (sensor name -> (camera, :class:`gridvision.encoder.extract.LinePoints`), stacked in this order
        as :func:`gridvision.encoder.tracking.observations` stacks them) over ``inlier`` (n,) bool:
        ``k sqrt(lambda_max(R (M Sigma M^T + s_line^2 ML ML^T) R^T + Sigma_stator))``; inf
        without points."""
        sens = self.sensitivity(R, lines, inlier, with_lines=True)
        if sens is None:
            return float("inf")
        M, ML = sens
        S = R @ (M @ self.cov @ M.T + self.line_var_mm2 * ML @ ML.T) @ R.T + self.stator_cov
        lam = float(np.linalg.eigvalsh(0.5 * (S + S.T))[-1])
        return k * math.sqrt(max(lam, 0.0))

    def sensitivity(self, R: np.ndarray, lines: dict, inlier: np.ndarray, with_lines: bool = False):
        """M (3, n_theta): the rotor-frame pose change ``R <- R exp(M d_theta)`` of a rig error
        d_theta (rows of :func:`rig_covariance`; columns without variance are 0), None when no
        point or a singular fit.  With ``with_lines`` also ML (3, n_lines): the pose change per mm
        of print offset of each line seen (keys: family, index).  Arguments as :meth:`term_rad`."""
        g = self.rig.grid
        da0, db0 = math.radians(g.d_alpha_deg), math.radians(g.d_beta_deg)
        R1 = float(self.rig.radius_mm)
        n_cam = len(self.cam_cols)
        # evaluations per sensor: 0 nominal, 1..n_cam camera columns, then radius, then 3 poses
        rows_w, rows_t, rows_l = [], [], []
        start = 0
        for name, (_, lp) in lines.items():
            n = len(lp)
            sel = np.asarray(inlier[start : start + n], bool)
            start += n
            if not sel.any():
                continue
            uv = lp.uv_px[sel]
            fam, idx, mmpp = lp.family[sel], lp.index[sel], lp.mm_per_px[sel]
            p = self._sphere_dirs(name, uv)  # (E, n, 3) stator
            p_rot = p @ R  # rows: R^T p
            # the pose perturbations R exp(w): p_rot <- exp(w)^T p_rot
            p_w = np.stack([p_rot[0] @ W for W in self._w_steps])
            allp = np.concatenate([p_rot, p_w])  # (E + 3, n, 3)
            a = np.arctan2(np.hypot(allp[..., 1], allp[..., 2]), allp[..., 0])
            b = np.arctan2(allp[..., 2], allp[..., 1])
            scale = R1 / mmpp

            r_a = a - idx * da0
            r_b = np.sin(a) * ((b - idx * db0 + np.pi) % (2 * np.pi) - np.pi)
            r_all = np.where(fam == 0, r_a, r_b) * scale  # (E + 3, n)
            r0 = r_all[0]
            Jw = ((r_all[-3:] - r0) / _STEP_POSE_RAD).T  # (n, 3)
            # the rig's columns: each sensor's own camera columns, then the radius
            Jc = np.zeros((len(uv), len(self.names) * _N_P))
            s = self.names.index(name)
            for j, c in enumerate(self.cam_cols):
                Jc[:, s * _N_P + c] = (r_all[1 + j] - r0) / _STEPS[c]
            Jr = ((r_all[1 + n_cam] - r0) / _STEP_RADIUS_MM)[:, None]
            rows_w.append(Jw)
            rows_t.append(np.concatenate([Jc, Jr], axis=1))
            # a line printed e mm off (towards larger alpha, or beta) moves the residuals of its
            # points, read against the nominal grid, by +e / mm_per_px
            rows_l.append((fam * 100000 + idx, 1.0 / mmpp))
        if not rows_w:
            return None
        Jw = np.concatenate(rows_w)
        Jt = np.concatenate(rows_t)
        try:
            Hinv = np.linalg.inv(Jw.T @ Jw)
        except np.linalg.LinAlgError:
            return None
        M = -Hinv @ (Jw.T @ Jt)  # (3, n_theta)
        if not with_lines:
            return M
        key = np.concatenate([k_ for k_, _ in rows_l])
        col = np.concatenate([c_ for _, c_ in rows_l])
        uniq, which = np.unique(key, return_inverse=True)
        G = np.zeros((len(uniq), 3))
        np.add.at(G, which, Jw * col[:, None])  # J_w^T J_line, per line
        return M, -Hinv @ G.T


def rig_model(rig: Rig) -> RigModel | None:
    """The :class:`RigModel` of a rig that states an uncertainty; None for an exact rig (no term)."""
    if rig.uncertainty.exact:
        return None
    return RigModel(rig)
