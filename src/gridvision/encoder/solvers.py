"""Orientation solvers: the patent's closed forms and a least-squares rotation fit.

(i) Closed forms of US 5,319,577, re-derived (errata noted where they are used):

* :func:`patent_alpha_beta_of_centre` -- the optical centre's rotor angles (alpha_Q, beta_Q)
  from two nodes on one beta-line around it (eq. 16-19);
* :func:`patent_shaft_dual` -- the shaft from alpha_Q1 and alpha_Q2 (eq. 20-24), with the root
  chosen by the feasible shaft range;
* :func:`patent_shaft_single` -- the shaft from the H-axis crossings of two alpha-lines
  (eq. 3, 13, 14), cos Theta's sign from a prior or the feasible range;
* :func:`patent_spin` -- the spin from the shaft and (alpha_Q, beta_Q) (eq. 5, 8-11).

(ii) :func:`fit_rotation` -- Gauss-Newton over all identified centre-line points of all sensors
(each point must lie on its alpha-circle or beta-meridian), robustly reweighted, with the RMS
residual in pixels and the rotation covariance; :func:`wahba` -- the closed-form best rotation
between matched point sets (SVD), used to start it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core import kernels as _k
from ..core.conventions import matrix_from_patent_angles

__all__ = [
    "wahba",
    "LineObservations",
    "FitResult",
    "fit_rotation",
    "residuals_px",
    "normal_equations",
    "patent_alpha_beta_of_centre",
    "patent_shaft_dual",
    "patent_shaft_single",
    "patent_spin",
    "patent_rotation",
]


def wahba(p_stator: np.ndarray, p_rotor: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rotation R_stator_from_rotor ``(3, 3)`` minimising sum w |p_stator - R p_rotor|^2
    (Wahba's problem), by scipy's ``Rotation.align_vectors`` (the project's one rotation engine).

    ``p_*``: (n, 3), n >= 2 non-parallel directions; ``weights``: (n,), default 1.
    """
    from scipy.spatial.transform import Rotation

    R, _ = Rotation.align_vectors(np.asarray(p_stator, float), np.asarray(p_rotor, float), weights=weights)
    return R.as_matrix()


@dataclass(frozen=True)
class LineObservations:
    """Centre-line points of all sensors stacked for the fit.

    d_stator : (n, 3) unit stator-frame directions of the sphere points the pixels see;
    family : (n,) 0 alpha, 1 beta; index : (n,) line index; mm_per_px : (n,) surface distance
    per pixel across the line at the point (turns mm residuals into px); sensor : (n,) int.
    """

    d_stator: np.ndarray
    family: np.ndarray
    index: np.ndarray
    mm_per_px: np.ndarray
    sensor: np.ndarray
    edge: np.ndarray | None = None  # (n,) the other index of the edge each point lies on
    frac: np.ndarray | None = None  # (n,) site position along that edge (cells)

    def __len__(self) -> int:
        return len(self.family)


@dataclass(frozen=True)
class FitResult:
    """The least-squares rotation of :func:`fit_rotation`.

    R_stator_from_rotor (3, 3); residual_px RMS over the inliers; residuals_px (n,) signed px
    of every point; inlier (n,) bool; cov_stator_rad2 (3, 3) covariance of a small stator-frame
    rotation (rad^2); iterations, converged; initial_residuals_px (n,) at the starting pose;
    H_rotor (3, 3) unweighted J^T J over the inliers (px^2 / rad^2).
    """

    R_stator_from_rotor: np.ndarray
    residual_px: float  # RMS over inliers
    residuals_px: np.ndarray  # (n,) signed, all points
    inlier: np.ndarray  # (n,) bool
    cov_stator_rad2: np.ndarray  # (3, 3) covariance of a small stator-frame rotation
    iterations: int
    converged: bool
    initial_residuals_px: np.ndarray | None = None  # (n,) at the starting pose
    H_rotor: np.ndarray | None = None  # (3, 3) unweighted J^T J over the inliers (px^2/rad^2), rotor frame


def _kernel_args(obs: LineObservations):
    return (
        np.ascontiguousarray(obs.d_stator, float),
        np.ascontiguousarray(obs.family, np.int64),
        np.ascontiguousarray(obs.index, np.int64),
        np.ascontiguousarray(obs.mm_per_px, float),
    )


def normal_equations(R, obs: LineObservations, grid, radius_mm: float, huber_px: float, inlier):
    """Residuals (px) and the weighted normal equations (compiled, :mod:`gridvision.core.kernels`).

    alpha-line point: r = R1 (alpha(R^T d) - k d_alpha); beta-line point:
    r = R1 sin(alpha) wrap(beta(R^T d) - j d_beta); both divided by mm_per_px.  With a
    rotor-frame right perturbation R <- R exp([omega]), dp = p x omega, so
    d alpha / d omega = (0, z, -y) / rho and d beta / d omega = (-1, x y / rho^2, x z / rho^2).
    """
    return _k.normal_equations(
        _k.as_matrix(R),
        *_kernel_args(obs),
        float(np.deg2rad(grid.d_alpha_deg)),
        float(np.deg2rad(grid.d_beta_deg)),
        float(radius_mm),
        float(huber_px),
        np.ascontiguousarray(inlier, dtype=np.bool_),
    )


def residuals_px(R, obs: LineObservations, grid, radius_mm: float) -> np.ndarray:
    """Signed residuals (px) of every point under R (see :func:`normal_equations`)."""
    return _k.residuals(
        _k.as_matrix(R),
        *_kernel_args(obs),
        float(np.deg2rad(grid.d_alpha_deg)),
        float(np.deg2rad(grid.d_beta_deg)),
        float(radius_mm),
    )


def fit_rotation(
    R0: np.ndarray,
    obs: LineObservations,
    grid,
    radius_mm: float,
    iterations: int = 8,
    huber_px: float = 0.5,
    outlier_px: float = 2.5,
) -> FitResult:
    """Least-squares rotation over centre-line points (Gauss-Newton, Huber weights).

    Each alpha-line point must lie at alpha = k d_alpha, each beta-line point at
    beta = j d_beta; residuals are surface distances converted to pixels.  Up to
    ``iterations`` steps R <- R exp(-H^-1 g) from R0 (:func:`normal_equations`); from the
    second step on, points beyond max(``outlier_px``, 4 robust sigma) of the previous step are
    set aside; it stops when a step is below 1e-9 rad.  Points whose residual then exceeds
    ``outlier_px`` (dust, highlights) are outliers and are excluded from the final normal
    matrix.  The covariance is sigma^2 (J^T J)^-1 with sigma^2 the inliers' residual sum of
    squares over n - 3, for a small rotation in the stator frame (rad^2).  The loop is one
    compiled kernel (:func:`gridvision.core.kernels.fit_rotation`).
    """
    R, r, inl, H, r0, it, converged, rms, cov = _k.fit_rotation(
        _k.as_matrix(R0),
        *_kernel_args(obs),
        math.radians(grid.d_alpha_deg),
        math.radians(grid.d_beta_deg),
        float(radius_mm),
        float(huber_px),
        float(outlier_px),
        int(iterations),
    )
    return FitResult(R, float(rms), r, inl, cov, int(it), bool(converged), r0, H)


# --------------------------------------------------------------------------- patent closed forms


def patent_alpha_beta_of_centre(alpha_b1, alpha_b3, xi_b1, xi_b3, beta_b1, side: float):
    """(alpha_Q, beta_Q) of an optical centre from nodes b1, b3 on one beta-line (eq. 16-19).

    b1 and b3 are adjacent nodes of the beta-line beta_b1 (alpha_b3 = alpha_b1 + d_alpha);
    xi = angle between the node and Q seen from the centre (eq. 12, xi = asin(r_obj / R1); we
    take it from the sphere points directly).  The spherical law of cosines gives
    cos xi_b = cos a_b cos a_Q + sin a_b sin a_Q cos dbeta (eq. 16a, b), two equations in
    (cos a_Q, sin a_Q cos dbeta) solved linearly; beta_Q = beta_b1 - side * dbeta (eq. 19),
    ``side`` = +1 or -1 saying on which side of the beta-line Q lies (the patent reads it off
    the image, FIG. 2E).

    Erratum: eq. 17-18 as printed mix xi and alpha terms (e.g. "cos a_b1 sin a_b3 -
    cos xi_b3 sin a_b1"); the linear solution below is Cramer's rule on eq. 16.
    """
    c1, c3 = np.cos(xi_b1), np.cos(xi_b3)
    M = np.array([[np.cos(alpha_b1), np.sin(alpha_b1)], [np.cos(alpha_b3), np.sin(alpha_b3)]])
    x, y = np.linalg.solve(M, np.array([c1, c3]))  # x = cos a_Q, y = sin a_Q cos dbeta
    # a_Q from its cosine and the unit constraint with the sine (both b's near Q)
    alpha_Q = np.arccos(np.clip(x, -1.0, 1.0))
    s = np.sin(alpha_Q)
    dbeta = np.arccos(np.clip(y / max(s, 1e-12), -1.0, 1.0))
    return alpha_Q, beta_b1 - side * dbeta


def patent_shaft_dual(alpha_Q1, alpha_Q2, A_Q1, A_Q2, max_inclination_rad: float):
    """Shaft (cos A, cos Phi, cos Theta) from the two optical centres' alphas (eq. 20-24).

    Q1 = [cos A_Q1, sin A_Q1, 0], Q2 = [cos A_Q2, 0, sin A_Q2]; u . Q = cos alpha_Q gives
    cos Phi = (cos a_Q1 - cos A_Q1 cos A) / sin A_Q1 and cos Theta likewise (eq. 22-23, here for
    any A_Q1, A_Q2); the unit norm (eq. 1) is a quadratic in c = cos A,
    (1 + k1^2 + k2^2) c^2 - 2 (k1 m1 + k2 m2) c + m1^2 + m2^2 - 1 = 0 with
    m = cos a_Q / sin A_Q, k = cos A_Q / sin A_Q.  For A_Q1 = A_Q2 this is eq. 24 with
    N = (1 + cos^2 A_Q1)(cos^2 a_Q1 + cos^2 a_Q2 - sin^2 A_Q1) (eq. 24c prints "cos^2 Q1").
    The root is the feasible one: the shaft within ``max_inclination_rad`` of +X (cos A >=
    cos max); if both are feasible, the one nearer +X.  Returns (u (3,), n_feasible_roots).
    """
    m1, m2 = np.cos(alpha_Q1) / np.sin(A_Q1), np.cos(alpha_Q2) / np.sin(A_Q2)
    k1, k2 = np.cos(A_Q1) / np.sin(A_Q1), np.cos(A_Q2) / np.sin(A_Q2)
    a = 1 + k1 * k1 + k2 * k2
    b = -2 * (k1 * m1 + k2 * m2)
    c = m1 * m1 + m2 * m2 - 1
    disc = b * b - 4 * a * c
    roots = (-b + np.array([1.0, -1.0]) * np.sqrt(max(disc, 0.0))) / (2 * a)
    cands = [np.array([cA, m1 - k1 * cA, m2 - k2 * cA]) for cA in roots]
    feas = [u for u in cands if u[0] >= np.cos(max_inclination_rad) - 1e-9]
    pick = max(feas or cands, key=lambda u: u[0])
    return pick / np.linalg.norm(pick), len(feas)


def shaft_roots(e1_stator: np.ndarray, e2_stator: np.ndarray, alpha_1: float, alpha_2: float) -> np.ndarray:
    """Both unit shafts u ``(2, 3)`` with u . e1 = cos alpha_1 and u . e2 = cos alpha_2 (rad; e1,
    e2 unit stator directions), the geometry behind the patent's closed forms for any placement:
    with e1 = Q1 on the XY-plane and e2 = Q2 on the XZ-plane it is eq. 20-24
    (:func:`patent_shaft_dual`), with e1, e2 on the XY-plane eq. 3, 13, 14
    (:func:`patent_shaft_single`).  A mis-mounted sensor's optical centre leaves its plane, and
    the closed forms then need this general form.  u = a e1 + b e2 + t (e1 x e2); a, b from the
    two dot products, t = +-sqrt(1 - |a e1 + b e2|^2) / |e1 x e2| from the unit norm (eq. 1); a
    negative radicand (noise) is clipped to 0."""
    e1, e2 = np.asarray(e1_stator, float), np.asarray(e2_stator, float)
    g = float(e1 @ e2)
    n = np.cross(e1, e2)
    s2 = float(n @ n)
    c1, c2 = np.cos(alpha_1), np.cos(alpha_2)
    a = (c1 - g * c2) / s2
    b = (c2 - g * c1) / s2
    base = a * e1 + b * e2
    t = np.sqrt(max(0.0, 1.0 - float(base @ base)) / s2)
    roots = np.stack([base + t * n, base - t * n])
    return roots / np.linalg.norm(roots, axis=1, keepdims=True)


def patent_shaft_single(A_e1, A_e2, alpha_e1, alpha_e2, theta_sign: float = 1.0):
    """Shaft from two points e1, e2 on the XY-plane with known alphas (eq. 3, 13, 14).

    cos alpha_e = cos A_e cos A + sin A_e cos Phi (eq. 3a) for e1 and e2 is linear in
    (cos A, cos Phi); cos Theta = +-sqrt(1 - cos^2 A - cos^2 Phi) (eq. 1), its sign given by
    ``theta_sign`` (from a prior or the feasible range; one sensor on the XY-plane cannot see
    it, which is why the patent prefers a second sensor).  The determinant is
    sin(A_e2 - A_e1), which eq. 14 writes as sin(xi_e2 + xi_e1) via eq. 13.
    """
    M = np.array([[np.cos(A_e1), np.sin(A_e1)], [np.cos(A_e2), np.sin(A_e2)]])
    cA, cPhi = np.linalg.solve(M, np.array([np.cos(alpha_e1), np.cos(alpha_e2)]))
    cT = theta_sign * np.sqrt(max(0.0, 1.0 - cA * cA - cPhi * cPhi))
    u = np.array([cA, cPhi, cT])
    return u / np.linalg.norm(u)


def patent_spin(u_stator: np.ndarray, q_stator: np.ndarray, beta_Q: float) -> float:
    """Spin (rad) from the shaft, an optical centre Q's stator direction and its beta_Q.

    Patent eq. 8: spin = beta_Q +- |dphi|, dphi being the angle about u between f2 (where the
    vw-plane cuts the XY-plane, eq. 5) and f3 (Q's projection on the vw-plane).  Eq. 9-11 give
    cos dphi; re-derived, cos dphi = (q . f2) / sin alpha_Q, i.e. eq. 10 with A_Q in place of
    the printed alpha_Q1 in its first factors (erratum).  The sign (the patent's +-) is that of
    (f2 x q) . u.  In gridvision's convention spin is the angle from f2 to v, so
    spin = angle(f2 -> f3) - beta_Q.
    """
    from ..core.conventions import patent_spin_reference

    u = u_stator / np.linalg.norm(u_stator)
    f2 = patent_spin_reference(u)
    q_perp = q_stator - (q_stator @ u) * u
    sin_aQ = np.linalg.norm(q_perp)
    cos_dphi = np.clip((q_stator @ f2) / max(sin_aQ, 1e-12), -1.0, 1.0)
    sign = 1.0 if np.cross(f2, q_stator) @ u >= 0 else -1.0
    dphi = sign * np.arccos(cos_dphi)
    return float(np.angle(np.exp(1j * (dphi - beta_Q))))


def patent_rotation(u_stator: np.ndarray, spin_rad: float) -> np.ndarray:
    """R_stator_from_rotor from a unit shaft and the patent spin."""
    u = np.clip(u_stator, -1.0, 1.0)
    return matrix_from_patent_angles(np.arccos(u[0]), np.arccos(u[1]), np.arccos(u[2]), spin_rad)
