"""Frames, angle conventions and conversions: the one module that owns them.

Internal convention (stated once, used everywhere; see ``docs/conventions.md``):

* **Stator frame XYZ** (the patent's): origin at the sphere centre, **+X out of the stator
  opening** (the rest direction of the shaft), Y and Z completing a right-handed frame.
* **Rotor frame uvw**: origin at the sphere centre, **+u along the shaft** (it pierces the sphere
  at the patent's point P), v and w completing a right-handed frame.  At the rest pose
  ``R_stator_from_rotor = I`` (u = X, v = Y, w = Z).
* A rotation ``R_stator_from_rotor`` maps rotor coordinates to stator coordinates:
  ``p_stator = R_stator_from_rotor @ p_rotor``.  It is an *active* rotation of the rotor.
* Quaternions in files and public APIs are **scalar-first (w, x, y, z)** and named ``*_wxyz``;
  scipy's ``Rotation`` (scalar-last) is the one rotation engine and is only used inside.
* The paper (Lee & Zhou 2003) uses a stator frame with **+Z along the rest shaft** and a body
  frame xyz with z along the shaft.  ``R_PAPER_FROM_PATENT`` maps patent axes to paper axes
  (X_patent -> Z_paper, Y_patent -> X_paper, Z_patent -> Y_paper) for both stator and rotor, so
  ``R_paper = P @ R_patent @ P.T``.
* Radians inside; degrees only at the edges (files, CLI, reports), in names ending ``_deg``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "R_PAPER_FROM_PATENT",
    "R_GL_FROM_CV",
    "as_rotation_matrix",
    "matrix_from_quat_wxyz",
    "quat_wxyz_from_matrix",
    "matrix_from_rotvec",
    "rotvec_from_matrix",
    "angular_velocity_rad_s",
    "exp_so3",
    "log_so3",
    "patent_angles_from_matrix",
    "matrix_from_patent_angles",
    "paper_angles_from_matrix",
    "matrix_from_paper_angles",
    "shaft_from_paper_tilt",
    "paper_tilt_from_shaft",
    "rotor_alpha_beta_from_direction",
    "direction_from_rotor_alpha_beta",
    "angle_between_rotations",
]

#: Patent stator/rotor axes expressed in the paper's: column k is patent axis k in paper axes.
#: X_patent (rest shaft) -> Z_paper, Y_patent -> X_paper, Z_patent -> Y_paper.
R_PAPER_FROM_PATENT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])

#: OpenCV camera axes (x right, y down, z forward) to OpenGL/pyrender camera axes
#: (x right, y up, z backward).  It is its own inverse.
R_GL_FROM_CV = np.diag([1.0, -1.0, -1.0])

#: Below this |sin| the patent spin reference line (vw-plane cut with the XY-plane) and the
#: paper's azimuth are undefined; conversions fall back to a documented reference.
SINGULAR_EPS = 1e-9


def as_rotation_matrix(R, name: str = "R") -> np.ndarray:
    """Validate ``R`` as ``(..., 3, 3)`` proper rotation matrices and return it as float64;
    a :class:`scipy.spatial.transform.Rotation` (single or stacked) is taken as its matrices.

    Raises ``ValueError`` naming ``name`` and what is wrong (shape, orthogonality, det).
    """
    if hasattr(R, "as_matrix") and callable(R.as_matrix):
        R = R.as_matrix()
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"{name}: expected shape (..., 3, 3), got {R.shape}")
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() if R.size else 0.0
    if err > 1e-6:
        raise ValueError(f"{name}: not orthonormal (max |R^T R - I| = {err:.2e})")
    if R.size and np.any(np.linalg.det(R) < 0):
        raise ValueError(f"{name}: determinant is -1 (a reflection, not a rotation)")
    return R


# --------------------------------------------------------------------------- quaternions etc.


def matrix_from_quat_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """``(..., 4)`` scalar-first quaternions -> ``(..., 3, 3)`` rotation matrices (normalised)."""
    q = np.asarray(q_wxyz, dtype=float)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternion: expected shape (..., 4) in (w, x, y, z) order, got {q.shape}")
    n = np.linalg.norm(q, axis=-1)
    if np.any(n < 1e-12) or not np.all(np.isfinite(q)):
        raise ValueError("quaternion: zero-length or non-finite quaternion")
    xyzw = np.concatenate([q[..., 1:], q[..., :1]], axis=-1)
    flat = Rotation.from_quat(xyzw.reshape(-1, 4)).as_matrix()
    return flat.reshape(q.shape[:-1] + (3, 3))


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations -> ``(..., 4)`` unit quaternions (w, x, y, z) with w >= 0."""
    R = as_rotation_matrix(R)
    xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz *= np.where(wxyz[:, :1] < 0, -1.0, 1.0)
    return wxyz.reshape(R.shape[:-2] + (4,))


def matrix_from_rotvec(rotvec_rad: np.ndarray) -> np.ndarray:
    """``(..., 3)`` rotation vectors (axis * angle, radians) -> ``(..., 3, 3)`` matrices."""
    v = np.ascontiguousarray(rotvec_rad, dtype=float)
    return Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(v.shape[:-1] + (3, 3))


def rotvec_from_matrix(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` matrices -> ``(..., 3)`` rotation vectors (radians, angle in [0, pi])."""
    R = as_rotation_matrix(R)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def exp_so3(omega_rad: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of one rotation vector ``(3,)`` (rad): Rodrigues' formula.

    The fast path for one rotation in the per-frame loop (scipy's ``Rotation`` costs tens of
    microseconds per call there); :func:`matrix_from_rotvec` is the batched, general one, and
    a test pins the two together.
    """
    w = np.asarray(omega_rad, float)
    th2 = float(w @ w)
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th2 < 1e-24:
        return np.eye(3) + K
    th = np.sqrt(th2)
    return np.eye(3) + (np.sin(th) / th) * K + ((1.0 - np.cos(th)) / th2) * (K @ K)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``(3,)`` (rad, angle in [0, pi]) of one rotation matrix: the inverse of
    :func:`exp_so3` (the fast path of :func:`rotvec_from_matrix`).  Near pi it falls back to
    scipy, where the skew part vanishes."""
    R = np.asarray(R, float)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = 0.5 * float(np.sqrt(v @ v))
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    th = float(np.arctan2(s, c))
    if th < 1e-12:
        return 0.5 * v
    if th > np.pi - 1e-6:
        return rotvec_from_matrix(R)
    return v * (th / (2.0 * s))


def angular_velocity_rad_s(R_a: np.ndarray, R_b: np.ndarray, dt_s: float) -> np.ndarray:
    """Constant angular velocity ``(3,)`` (rad/s, stator frame) taking ``R_a`` to ``R_b`` in
    ``dt_s``: ``R_b = exp([w] dt) R_a``."""
    return log_so3(np.asarray(R_b, float) @ np.asarray(R_a, float).T) / float(dt_s)


def angle_between_rotations(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle (radians, ``(...)``) between two rotations, robust near 0 and pi."""
    R_a = np.asarray(R_a, dtype=float)
    R_b = np.asarray(R_b, dtype=float)
    R_rel = np.swapaxes(R_a, -1, -2) @ R_b
    # sin from the skew part and cos from the trace: atan2 stays accurate at both ends.
    skew = np.stack(
        [R_rel[..., 2, 1] - R_rel[..., 1, 2], R_rel[..., 0, 2] - R_rel[..., 2, 0], R_rel[..., 1, 0] - R_rel[..., 0, 1]],
        axis=-1,
    )
    s = 0.5 * np.linalg.norm(skew, axis=-1)
    c = 0.5 * (np.trace(R_rel, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)


# --------------------------------------------------------------------------- rotor grid angles


def rotor_alpha_beta_from_direction(d_rotor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grid angles of rotor-frame directions ``(..., 3)`` (need not be unit).

    alpha = angle from +u in [0, pi]; beta = angle about u from +v towards +w in [0, 2 pi)
    (design notes sec. 2; patent col. "alpha_(.)", "beta_(.)" definitions).  beta is 0 on the
    u axis itself.
    """
    d = np.asarray(d_rotor, dtype=float)
    rho = np.hypot(d[..., 1], d[..., 2])
    alpha = np.arctan2(rho, d[..., 0])
    beta = np.mod(np.arctan2(d[..., 2], d[..., 1]), 2.0 * np.pi)
    return alpha, beta


def direction_from_rotor_alpha_beta(alpha_rad: np.ndarray, beta_rad: np.ndarray) -> np.ndarray:
    """Unit rotor-frame direction ``(..., 3)`` of grid angles: [cos a, sin a cos b, sin a sin b]."""
    a = np.asarray(alpha_rad, dtype=float)
    b = np.asarray(beta_rad, dtype=float)
    return np.stack([np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)], axis=-1)


# --------------------------------------------------------------------------- patent angles


def patent_spin_reference(u_stator: np.ndarray) -> np.ndarray:
    """Unit vector f2 along the cut of the vw-plane with the XY-plane, ``(..., 3)``.

    Patent sec. 2.2: the spin is measured "from the right-half of the XY-plane" to +v.  We take
    f2 = normalise(Z x u), which is +Y at the rest pose (u = X), so spin = 0 there.  Where u is
    (anti)parallel to Z the cut is undefined; we then take f2 = +Y (documented fallback).
    Erratum: patent eq. 5 prints tan A_f2 = cos A / cos Phi; f2 . u = 0 with
    f2 = [cos A_f2, sin A_f2, 0] gives tan A_f2 = -cos A / cos Phi.
    """
    u = np.asarray(u_stator, dtype=float)
    f2 = np.stack([-u[..., 1], u[..., 0], np.zeros_like(u[..., 0])], axis=-1)
    n = np.linalg.norm(f2, axis=-1, keepdims=True)
    fallback = np.broadcast_to(np.array([0.0, 1.0, 0.0]), f2.shape)
    return np.where(n > SINGULAR_EPS, f2 / np.maximum(n, SINGULAR_EPS), fallback)


def patent_angles_from_matrix(R_stator_from_rotor: np.ndarray) -> np.ndarray:
    """Patent angles ``(..., 4)`` = (A, Phi, Theta, spin_phi) in radians.

    u = [cos A, cos Phi, cos Theta] in XYZ (patent eq. 2, with eq. 1 the unit norm), each of
    A, Phi, Theta in [0, pi]; spin phi in (-pi, pi] is the right-handed angle about u from the
    reference line f2 (see ``patent_spin_reference``) to +v.
    """
    R = as_rotation_matrix(R_stator_from_rotor, "R_stator_from_rotor")
    u, v = R[..., :, 0], R[..., :, 1]
    A, Phi, Theta = (np.arccos(np.clip(u[..., k], -1.0, 1.0)) for k in range(3))
    f2 = patent_spin_reference(u)
    spin = np.arctan2(np.einsum("...i,...i", np.cross(f2, v), u), np.einsum("...i,...i", f2, v))
    return np.stack([A, Phi, Theta, spin], axis=-1)


def matrix_from_patent_angles(A_rad, Phi_rad, Theta_rad, spin_rad) -> np.ndarray:
    """Inverse of :func:`patent_angles_from_matrix` -> ``(..., 3, 3)`` R_stator_from_rotor.

    The three direction angles must satisfy cos^2 A + cos^2 Phi + cos^2 Theta = 1 (patent
    eq. 1) to within 1e-6; a ``ValueError`` says by how much they miss.
    """
    c = np.stack(np.broadcast_arrays(np.cos(A_rad), np.cos(Phi_rad), np.cos(Theta_rad)), axis=-1)
    norm_err = np.abs(np.sum(c**2, axis=-1) - 1.0)
    if np.any(norm_err > 1e-6):
        raise ValueError(
            f"patent angles: cos^2 A + cos^2 Phi + cos^2 Theta must be 1 (eq. 1); off by up to {norm_err.max():.3g}"
        )
    u = c / np.linalg.norm(c, axis=-1, keepdims=True)
    f2 = patent_spin_reference(u)
    g = np.cross(u, f2)
    s = np.asarray(spin_rad, dtype=float)[..., None]
    v = np.cos(s) * f2 + np.sin(s) * g
    w = np.cross(u, v)
    return np.stack([u, v, w], axis=-1)


# --------------------------------------------------------------------------- paper angles


def shaft_from_paper_tilt(phi_X_rad, phi_Y_rad) -> np.ndarray:
    """Paper-frame unit shaft direction ``(..., 3)`` from the tilt angles (phi_X, phi_Y).

    Paper eq. 10: x_P = z_P tan(phi_Y), y_P = z_P tan(phi_X), |r_P| = R.  Erratum: eq. 10b's
    sign contradicts eq. 9 (whose rows are the right-hand rule v = w x r); a positive
    rotation about X moves P towards -Y, so we use y_P = -z_P tan(phi_X).  Valid for
    |phi_X|, |phi_Y| < 90 deg (gamma < 90 deg, the paper's working range).
    """
    tx, ty = np.tan(phi_X_rad), np.tan(phi_Y_rad)
    d = np.stack(np.broadcast_arrays(ty, -tx, np.ones_like(tx * ty)), axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def paper_tilt_from_shaft(z_paper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`shaft_from_paper_tilt`: (phi_X, phi_Y) in radians for z_P > 0."""
    z = np.asarray(z_paper, dtype=float)
    return np.arctan2(-z[..., 1], z[..., 2]), np.arctan2(z[..., 0], z[..., 2])


def _swing_about_Z(z_hat: np.ndarray) -> np.ndarray:
    """Minimal rotation ``(..., 3, 3)`` taking +Z to unit ``z_hat`` (about the axis Z x z_hat).

    Singular only for z_hat = -Z (gamma = 180 deg), outside the paper's range; there we rotate
    about X.
    """
    z = np.asarray(z_hat, dtype=float)
    axis = np.stack([-z[..., 1], z[..., 0], np.zeros_like(z[..., 0])], axis=-1)
    s = np.linalg.norm(axis, axis=-1)
    gamma = np.arctan2(s, z[..., 2])
    unit = np.where(
        s[..., None] > SINGULAR_EPS, axis / np.maximum(s, SINGULAR_EPS)[..., None], np.array([1.0, 0.0, 0.0])
    )
    return matrix_from_rotvec(unit * gamma[..., None])


def matrix_from_paper_angles(phi_X_rad, phi_Y_rad, phi_z_rad) -> np.ndarray:
    """Paper (phi_X, phi_Y, phi_z) -> patent-frame R_stator_from_rotor ``(..., 3, 3)``.

    The shaft follows the tilt angles (:func:`shaft_from_paper_tilt`, paper eq. 10); the body
    is the minimal swing from +Z to the shaft applied after a spin phi_z about the body z axis:
    R_paper = Swing(z_hat) @ Rz(phi_z).  At gamma = 0 this is Rz(phi_z), and for motions that
    start at alpha = gamma = 0 and tilt about one fixed axis it equals the paper's integrated
    (phi_X, phi_Y, phi_z) exactly.
    """
    z_hat = shaft_from_paper_tilt(phi_X_rad, phi_Y_rad)
    pz = np.broadcast_to(np.asarray(phi_z_rad, dtype=float), z_hat.shape[:-1])
    Rz = matrix_from_rotvec(np.stack([np.zeros_like(pz), np.zeros_like(pz), pz], axis=-1))
    R_paper = _swing_about_Z(z_hat) @ Rz
    P = R_PAPER_FROM_PATENT
    return P.T @ R_paper @ P


def paper_angles_from_matrix(R_stator_from_rotor: np.ndarray) -> np.ndarray:
    """Patent-frame R_stator_from_rotor -> paper angles ``(..., 5)`` in radians.

    Columns: (phi_X, phi_Y, phi_z, alpha, gamma).  gamma = angle of the shaft from paper +Z and
    alpha its azimuth from paper +X (paper eq. 3); phi_z is the twist of the swing-twist
    decomposition (see :func:`matrix_from_paper_angles`), in (-pi, pi].  phi_X, phi_Y are
    defined for gamma < 90 deg; at alpha = gamma = 0 alpha is reported as 0.
    """
    R = as_rotation_matrix(R_stator_from_rotor, "R_stator_from_rotor")
    P = R_PAPER_FROM_PATENT
    R_paper = P @ R @ P.T
    z_hat = R_paper[..., :, 2]
    phi_X, phi_Y = paper_tilt_from_shaft(z_hat)
    gamma = np.arccos(np.clip(z_hat[..., 2], -1.0, 1.0))
    rho = np.hypot(z_hat[..., 0], z_hat[..., 1])
    alpha = np.where(rho > SINGULAR_EPS, np.arctan2(z_hat[..., 1], z_hat[..., 0]), 0.0)
    twist = np.swapaxes(_swing_about_Z(z_hat), -1, -2) @ R_paper
    phi_z = np.arctan2(twist[..., 1, 0], twist[..., 0, 0])
    return np.stack([phi_X, phi_Y, phi_z, alpha, gamma], axis=-1)
