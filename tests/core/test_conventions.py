"""Conventions: every conversion both ways on random orientations, singular neighbourhoods,
and the defining relations checked against independent computations."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gridvision.core import conventions as cv

from tolerances import ROUNDTRIP_RAD

quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)


def rand_R(n, seed=0):
    return Rotation.random(n, random_state=seed).as_matrix()


def assert_same_rotation(Ra, Rb, tol=ROUNDTRIP_RAD):
    ang = cv.angle_between_rotations(Ra, Rb)
    assert np.max(ang) < tol, f"max angle {np.max(ang):.3g} rad"


def test_constants_pinned():
    P = cv.R_PAPER_FROM_PATENT
    # patent X (rest shaft) is paper Z, patent Y is paper X, patent Z is paper Y
    assert np.array_equal(P @ [1, 0, 0], [0, 0, 1])
    assert np.array_equal(P @ [0, 1, 0], [1, 0, 0])
    assert np.array_equal(P @ [0, 0, 1], [0, 1, 0])
    assert np.isclose(np.linalg.det(P), 1.0)
    assert np.array_equal(cv.R_GL_FROM_CV, np.diag([1, -1, -1]))


@settings(max_examples=200, deadline=None)
@given(quats)
def test_quaternion_roundtrip(q):
    q = np.array(q) / np.linalg.norm(q)
    R = cv.matrix_from_quat_wxyz(q)
    q2 = cv.quat_wxyz_from_matrix(R)
    # double cover: q and -q are the same rotation; we return w >= 0
    assert q2[0] >= 0
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9
    # scalar-first order: an independent formula for the rotation of +X
    w, x, y, z = q
    assert np.allclose(R[:, 0], [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])


def test_rotvec_roundtrip():
    R = rand_R(500, 1)
    assert_same_rotation(cv.matrix_from_rotvec(cv.rotvec_from_matrix(R)), R)


def test_fast_exp_and_log_match_scipy_both_ways():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(9)
    rv = rng.normal(size=(300, 3))
    # angles over (0, pi), plus tiny ones and ones next to pi
    ang = np.concatenate([rng.uniform(0, np.pi, 294), [1e-14, 1e-9, 1e-6, np.pi - 1e-9, np.pi - 1e-7, 3.0]])
    rv *= (ang / np.linalg.norm(rv, axis=1))[:, None]
    for v in rv:
        R = cv.exp_so3(v)
        assert np.allclose(R, Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
        back = cv.log_so3(R)
        assert_same_rotation(cv.exp_so3(back), R)
        if np.linalg.norm(v) < np.pi - 1e-5:  # away from pi the vector itself comes back
            assert np.allclose(back, v, atol=1e-9)
    R = rand_R(100, 4)
    for Ri in R:
        assert np.allclose(cv.log_so3(Ri), Rotation.from_matrix(Ri).as_rotvec(), atol=1e-8)


def test_angle_between_rotations_matches_rotvec_norm():
    rv = np.random.default_rng(2).normal(size=(200, 3))
    rv *= (np.random.default_rng(3).uniform(0, np.pi, 200) / np.linalg.norm(rv, axis=1))[:, None]
    ang = cv.angle_between_rotations(np.eye(3), cv.matrix_from_rotvec(rv))
    assert np.allclose(ang, np.linalg.norm(rv, axis=1), atol=1e-12)


def test_patent_angles_roundtrip_random():
    R = rand_R(2000, 4)
    ang = cv.patent_angles_from_matrix(R)
    assert_same_rotation(cv.matrix_from_patent_angles(*ang.T), R)


def test_patent_angles_definitions():
    R = rand_R(300, 5)
    A, Phi, Theta, spin = cv.patent_angles_from_matrix(R).T
    u = R[:, :, 0]
    # patent eq. 2: u = [cos A, cos Phi, cos Theta]; eq. 1 holds
    assert np.allclose(np.stack([np.cos(A), np.cos(Phi), np.cos(Theta)], 1), u)
    assert np.allclose(np.cos(A) ** 2 + np.cos(Phi) ** 2 + np.cos(Theta) ** 2, 1)
    # spin: v rotated back by -spin about u lies in the XY-plane, on the Z x u side
    for Ri, s in zip(R, spin):
        v_ref = Rotation.from_rotvec(-s * Ri[:, 0]).apply(Ri[:, 1])
        assert abs(v_ref[2]) < 1e-9
        assert v_ref @ np.cross([0, 0, 1], Ri[:, 0]) > 0


def test_patent_rest_and_spin_sign():
    ang = cv.patent_angles_from_matrix(np.eye(3))
    assert np.allclose(ang, [0, np.pi / 2, np.pi / 2, 0])
    # a right-handed rotation of 30 deg about the shaft (X at rest) is spin +30 deg
    R = Rotation.from_euler("x", 30, degrees=True).as_matrix()
    assert np.isclose(np.rad2deg(cv.patent_angles_from_matrix(R)[3]), 30)


@pytest.mark.parametrize("eps", [1e-3, 1e-6, 1e-8])
def test_patent_singular_neighbourhood(eps):
    # shaft within eps of +Z (where the spin reference line is undefined) still round-trips
    rng = np.random.default_rng(6)
    for _ in range(50):
        u = np.array([eps * rng.normal(), eps * rng.normal(), 1.0])
        u /= np.linalg.norm(u)
        spin = rng.uniform(-np.pi, np.pi)
        A, Phi, Theta = np.arccos(u)
        R = cv.matrix_from_patent_angles(A, Phi, Theta, spin)
        assert_same_rotation(cv.matrix_from_patent_angles(*cv.patent_angles_from_matrix(R)), R)
    # exactly on Z: the documented fallback reference (+Y) is used, still a round trip
    R = cv.matrix_from_patent_angles(np.pi / 2, np.pi / 2, 0.0, 0.7)
    assert_same_rotation(cv.matrix_from_patent_angles(*cv.patent_angles_from_matrix(R)), R)


def test_patent_angles_reject_inconsistent():
    with pytest.raises(ValueError, match="eq. 1"):
        cv.matrix_from_patent_angles(0.1, 0.1, 0.1, 0.0)


def test_paper_angles_roundtrip_random_in_range():
    # random shafts with gamma < 89.9 deg (the paper's working range) and any spin
    rng = np.random.default_rng(7)
    n = 2000
    gamma = np.arccos(rng.uniform(np.cos(np.deg2rad(89.9)), 1, n))
    alpha = rng.uniform(-np.pi, np.pi, n)
    z = np.stack([np.sin(gamma) * np.cos(alpha), np.sin(gamma) * np.sin(alpha), np.cos(gamma)], 1)
    phi_X, phi_Y = cv.paper_tilt_from_shaft(z)
    phi_z = rng.uniform(-np.pi, np.pi, n)
    R = cv.matrix_from_paper_angles(phi_X, phi_Y, phi_z)
    out = cv.paper_angles_from_matrix(R)
    assert np.allclose(out[:, 0], phi_X, atol=1e-9)
    assert np.allclose(out[:, 1], phi_Y, atol=1e-9)
    assert np.allclose(np.angle(np.exp(1j * (out[:, 2] - phi_z))), 0, atol=1e-9)
    assert np.allclose(out[:, 4], gamma, atol=1e-7)
    assert_same_rotation(cv.matrix_from_paper_angles(*out[:, :3].T), R)


def test_paper_angles_eq3_and_eq10():
    # independent check of eq. 3 (shaft from alpha, gamma) and corrected eq. 10
    R = cv.matrix_from_paper_angles(np.deg2rad(10), np.deg2rad(-20), np.deg2rad(5))
    phi_X, phi_Y, phi_z, alpha, gamma = cv.paper_angles_from_matrix(R)
    z_paper = cv.R_PAPER_FROM_PATENT @ R[:, 0]
    assert np.allclose(z_paper, [np.sin(gamma) * np.cos(alpha), np.sin(gamma) * np.sin(alpha), np.cos(gamma)])
    assert np.isclose(z_paper[0], z_paper[2] * np.tan(np.deg2rad(-20)))
    assert np.isclose(z_paper[1], -z_paper[2] * np.tan(np.deg2rad(10)))


def test_paper_small_rotation_matches_angular_velocity_convention():
    # paper eq. 9 is the right-hand rule: a small rotation by d about fixed X gives phi_X = d
    d = 1e-4
    for axis, col in (("x", 0), ("y", 1)):
        R_paper = Rotation.from_euler(axis, d).as_matrix()
        P = cv.R_PAPER_FROM_PATENT
        out = cv.paper_angles_from_matrix(P.T @ R_paper @ P)
        assert np.isclose(out[col], d, rtol=1e-6)
    # and a rotation about the shaft (paper Z at rest) is phi_z
    R_paper = Rotation.from_euler("z", 0.3).as_matrix()
    P = cv.R_PAPER_FROM_PATENT
    assert np.allclose(cv.paper_angles_from_matrix(P.T @ R_paper @ P)[:3], [0, 0, 0.3])


@pytest.mark.parametrize("gamma_deg", [89.0, 89.9, 89.99])
def test_paper_near_gamma_90(gamma_deg):
    # near the paper's singularity the tilt angles grow towards 90 deg but stay invertible
    g = np.deg2rad(gamma_deg)
    for a in np.deg2rad([0, 30, 90, 135, -60]):
        z = np.array([np.sin(g) * np.cos(a), np.sin(g) * np.sin(a), np.cos(g)])
        phi_X, phi_Y = cv.paper_tilt_from_shaft(z)
        assert np.allclose(cv.shaft_from_paper_tilt(phi_X, phi_Y), z, atol=1e-9)
        R = cv.matrix_from_paper_angles(phi_X, phi_Y, 0.4)
        assert_same_rotation(cv.matrix_from_paper_angles(*cv.paper_angles_from_matrix(R)[:3]), R, tol=1e-7)


def test_rotor_alpha_beta_roundtrip():
    rng = np.random.default_rng(8)
    a = rng.uniform(1e-6, np.pi - 1e-6, 1000)
    b = rng.uniform(0, 2 * np.pi, 1000)
    a2, b2 = cv.rotor_alpha_beta_from_direction(cv.direction_from_rotor_alpha_beta(a, b) * 3.0)
    assert np.allclose(a2, a, atol=1e-12)
    assert np.allclose(np.angle(np.exp(1j * (b2 - b))), 0, atol=1e-9)


def test_as_rotation_matrix_rejects_bad():
    with pytest.raises(ValueError, match="shape"):
        cv.as_rotation_matrix(np.eye(2))
    with pytest.raises(ValueError, match="orthonormal"):
        cv.as_rotation_matrix(np.eye(3) * 2)
    with pytest.raises(ValueError, match="reflection"):
        cv.as_rotation_matrix(np.diag([1.0, 1.0, -1.0]))
